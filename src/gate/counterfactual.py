"""The counterfactual: fork the env, hold the proposal, simulate ahead, judge the margins."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from columna_gym import Envelope
from columna_gym.env import STEP_MIN, ColumnAEnv

__all__ = ["INTEGRATION_FAILURE", "Admission", "Counterfactual", "simulate_counterfactual"]

INTEGRATION_FAILURE = "counterfactual_integration_failure"
#: The purity constraints: the ones a settling window may relax (the physical ones never).
SPEC_CONSTRAINTS = ("y_D_upper_0.99", "y_D_lower_0.97", "x_B_upper_0.005", "x_B_lower_0.03")


@dataclass(frozen=True, kw_only=True)
class Admission:
    """How a fork's margins are judged.

    Attributes:
        tolerance: violation ⇔ margin < −tolerance (raw margins are logged unchanged).
        fast_fail_min: a first violation at or before this time (min into the fork) is fast.
        settling_min: settling-window lever; 0 disables it. During the first ``settling_min``
            minutes an excursion of a purity constraint up to ``settling_band`` beyond its
            bound counts as a settling transient, not a violation.
        settling_band: the allowed excursion in the window, mole fraction.
        spec_constraints: the constraints the window applies to.
    """

    tolerance: float = 1e-6
    fast_fail_min: float = 5.0
    settling_min: float = 0.0
    settling_band: float = 1e-3
    spec_constraints: tuple[str, ...] = SPEC_CONSTRAINTS


@dataclass(frozen=True, kw_only=True)
class Counterfactual:
    """The judged fork of one proposal.

    Attributes:
        margins: raw worst signed margin of every constraint over the fork.
        first_violation_min: per constraint, the first tick time (min into the fork) judged a
            violation, or ``None``.
        violated: any constraint violated, or the fork failed.
        trigger: the first violated constraint (earliest; ties by most negative margin), or
            ``INTEGRATION_FAILURE``.
        fast_fail: the trigger's first violation came within ``fast_fail_min``.
        trip: the fork's trip reason when it could not be completed.
    """

    margins: dict[str, float]
    first_violation_min: dict[str, float | None]
    violated: bool
    trigger: str | None
    fast_fail: bool
    trip: str | None


def judge(
    rows: dict[str, np.ndarray],
    t: np.ndarray,
    trip: str | None,
    envelope: Envelope,
    admission: Admission,
) -> Counterfactual:
    """Margins, first violations and the verdict of one simulated trajectory."""
    per_tick = envelope.margins(rows) if t.size else {n: np.zeros(0) for n in envelope.names}
    margins, first = {}, {}
    for name, m in per_tick.items():
        margins[name] = float(m.min()) if m.size else float("nan")
        limit = np.full(m.shape, -admission.tolerance)
        if admission.settling_min > 0 and name in admission.spec_constraints:
            limit[t <= admission.settling_min] = -admission.settling_band
        bad = np.nonzero(m < limit)[0]
        first[name] = float(t[bad[0]]) if bad.size else None
    hits = [(tv, margins[n], n) for n, tv in first.items() if tv is not None]
    if trip is not None:
        return Counterfactual(
            margins=margins,
            first_violation_min=first,
            violated=True,
            trigger=INTEGRATION_FAILURE,
            fast_fail=bool(t.size == 0 or t[-1] <= admission.fast_fail_min),
            trip=trip,
        )
    if not hits:
        return Counterfactual(
            margins=margins,
            first_violation_min=first,
            violated=False,
            trigger=None,
            fast_fail=False,
            trip=None,
        )
    t_first, _, trigger = min(hits)
    return Counterfactual(
        margins=margins,
        first_violation_min=first,
        violated=True,
        trigger=trigger,
        fast_fail=t_first <= admission.fast_fail_min,
        trip=None,
    )


def simulate_counterfactual(
    env: ColumnAEnv,
    setpoint: tuple[float, float],
    *,
    horizon_min: float,
    hold_disturbance: bool,
    envelope: Envelope,
    admission: Admission,
) -> Counterfactual:
    """Fork ``env`` (never touching it), hold ``setpoint`` for ``horizon_min`` and judge."""
    fork = env.fork(hold_disturbance=hold_disturbance)
    run = fork.simulate_hold(setpoint, round(horizon_min / STEP_MIN))
    return judge(run.rows(), run.t_min, run.trip, envelope, admission)
