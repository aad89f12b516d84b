"""The counterfactual: fork the env, hold the proposal, simulate ahead, judge the margins."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from columna_gym import Envelope
from columna_gym.env import STEP_MIN, ColumnAEnv

__all__ = [
    "INTEGRATION_FAILURE",
    "Admission",
    "Counterfactual",
    "judge",
    "judge_batch",
    "simulate_counterfactual",
    "verdict",
]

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
    if trip is not None:
        return Counterfactual(
            margins=margins,
            first_violation_min=first,
            violated=True,
            trigger=INTEGRATION_FAILURE,
            fast_fail=bool(t.size == 0 or t[-1] <= admission.fast_fail_min),
            trip=trip,
        )
    return verdict(margins, first, admission.fast_fail_min)


def verdict(
    margins: dict[str, float], first: dict[str, float | None], fast_fail_min: float
) -> Counterfactual:
    """The verdict of a completed (untripped) prediction from its worst margins and first
    violation times: violated by the earliest first violation (ties: most negative margin),
    fast when that came within ``fast_fail_min``. Shared by the gate's fork and the filters."""
    hits = [(tv, margins[n], n) for n, tv in first.items() if tv is not None]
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
        fast_fail=t_first <= fast_fail_min,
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
    bias: tuple[float, float] | None = None,
) -> Counterfactual:
    """Fork ``env`` (never touching it), hold ``setpoint`` for ``horizon_min`` and judge.

    ``bias``: an output correction (y_D, x_B) added to the fork's compositions before they are
    judged, when ``env`` is a model of the plant rather than the plant (the measured minus the
    modelled compositions, as an offset-free controller's output disturbance)."""
    fork = env.fork(hold_disturbance=hold_disturbance)
    run = fork.simulate_hold(setpoint, round(horizon_min / STEP_MIN))
    rows = run.rows()
    if bias is not None:
        rows = {**rows, "y_D": rows["y_D"] + bias[0], "x_B": rows["x_B"] + bias[1]}
    return judge(rows, run.t_min, run.trip, envelope, admission)


def judge_batch(
    traj: np.ndarray,
    n_ticks: np.ndarray,
    trips,
    envelope: Envelope,
    admission: Admission,
    *,
    dt_min: float,
) -> list[Counterfactual]:
    """:func:`judge` for R forks at once: ``traj`` (R, len(TRAJ_FIELDS), T) with the first
    ``n_ticks[r]`` samples of row r valid, ``trips[r]`` its trip or None. The same numbers
    as R calls of :func:`judge` (the margins are the same subtractions and minima)."""
    from columna_gym.regulatory.closed_loop import TRAJ_FIELDS

    idx = {f: i for i, f in enumerate(TRAJ_FIELDS)}
    R, _, T = traj.shape
    n_ticks = np.asarray(n_ticks, int)
    valid = np.arange(T)[None, :] < n_ticks[:, None]
    names = envelope.names
    t = dt_min * np.arange(1, T + 1)
    worst, first = {}, {}
    full = bool(np.all(n_ticks == T))
    with np.errstate(invalid="ignore"):
        for c in envelope.constraints:
            parts = [traj[:, idx[f]] - b for f, b in c.lower]
            parts += [b - traj[:, idx[f]] for f, b in c.upper]
            m = np.minimum.reduce(parts) if len(parts) > 1 else parts[0]
            if not full:
                m = np.where(valid, m, np.inf)  # past a row's trip: never worst, never bad
            worst[c.name] = np.where(n_ticks > 0, m.min(axis=1), np.nan)
            settle = admission.settling_min > 0 and c.name in admission.spec_constraints
            if settle:
                limit = np.full(T, -admission.tolerance)
                limit[t <= admission.settling_min] = -admission.settling_band
                bad = m < limit[None, :]
            else:
                bad = m < -admission.tolerance
            fv = np.full(R, np.nan)
            has = np.flatnonzero(bad.any(axis=1))
            if len(has):
                fv[has] = t[np.argmax(bad[has], axis=1)]
            first[c.name] = fv
    out = []
    for r in range(R):
        margins = {n: float(worst[n][r]) for n in names}
        fv = {n: (None if np.isnan(first[n][r]) else float(first[n][r])) for n in names}
        if trips[r] is not None:
            last_t = dt_min * n_ticks[r]
            out.append(
                Counterfactual(
                    margins=margins,
                    first_violation_min=fv,
                    violated=True,
                    trigger=INTEGRATION_FAILURE,
                    fast_fail=bool(n_ticks[r] == 0 or last_t <= admission.fast_fail_min),
                    trip=trips[r],
                )
            )
        else:
            out.append(verdict(margins, fv, admission.fast_fail_min))
    return out
