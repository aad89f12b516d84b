"""The counterfactual: hold the proposal on the env's rows (a fork that never moves the env),
simulate ahead, judge the margins; one function for the single and the batched gate."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from columna_gym import Envelope
from columna_gym.columns import Columns
from columna_gym.constraints import PAPER_ENVELOPE
from columna_gym.env import STEP_MIN
from columna_gym.regulatory import TRAJ_FIELDS

__all__ = [
    "HORIZON_MIN",
    "INTEGRATION_FAILURE",
    "PAPER_TOLERANCE",
    "PREDICTED_AT_MIN",
    "Admission",
    "Counterfactual",
    "counterfactuals",
    "judge",
    "simulate_counterfactual",
    "verdict",
    "violation_limits",
]

_FIELD = {f: i for i, f in enumerate(TRAJ_FIELDS)}

#: the paper gate's look-ahead: each proposal held on a fork for 30 min
HORIZON_MIN = 30.0
#: the trigger of a block whose counterfactual fork could not be integrated
INTEGRATION_FAILURE = "counterfactual_integration_failure"
#: The paper's gate: a margin below −this (mole fraction, kmol/min, kmol) is a violation
PAPER_TOLERANCE = 1e-6
#: The paper envelope's purity constraints: the ones a settling window may relax (the
#: physical ones never); a gate on another envelope passes its own.
SPEC_CONSTRAINTS = PAPER_ENVELOPE.purity_constraints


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
        tolerances: per constraint, a wider tolerance than ``tolerance`` ((name, tol)
            pairs): the noise-aware gate's, from the measurement model
            (:meth:`gate.CounterfactualGate` ``noise_tolerance``).
    """

    tolerance: float = PAPER_TOLERANCE
    fast_fail_min: float = 5.0
    settling_min: float = 0.0
    settling_band: float = 1e-3
    spec_constraints: tuple[str, ...] = SPEC_CONSTRAINTS
    tolerances: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True, kw_only=True)
class Counterfactual:
    """The judged fork of one proposal.

    Attributes:
        margins: raw worst signed margin of every constraint over the fork.
        first_violation_min: per constraint, the first tick time (min into the fork) judged a
            violation, or ``None``.
        violated: any constraint violated, or the fork failed.
        trigger: the first violated constraint (earliest; ties by most negative margin),
            also in a fork that tripped after it; ``INTEGRATION_FAILURE`` for a tripped fork
            with no violation before its trip.
        fast_fail: the trigger's first violation came within ``fast_fail_min``.
        trip: the fork's trip reason when it could not be completed (beside a named trigger
            too).
        predicted: the fork's (t_min, y_D, x_B) at :data:`PREDICTED_AT_MIN` (the times within
            the fork that it reached), as judged (with the estimate's output correction):
            what the gate's verdict tells a supervisor that revises (the feedback lever).
    """

    margins: dict[str, float]
    first_violation_min: dict[str, float | None]
    violated: bool
    trigger: str | None
    fast_fail: bool
    trip: str | None
    predicted: tuple[tuple[float, float, float], ...] = ()


#: the fork times (min) whose predicted compositions a verdict carries
PREDICTED_AT_MIN = (5.0, 15.0, 30.0)


def verdict(
    margins: dict[str, float],
    first: dict[str, float | None],
    fast_fail_min: float,
    predicted: tuple[tuple[float, float, float], ...] = (),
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
            predicted=predicted,
        )
    t_first, _, trigger = min(hits)
    return Counterfactual(
        margins=margins,
        first_violation_min=first,
        violated=True,
        trigger=trigger,
        fast_fail=t_first <= fast_fail_min,
        trip=None,
        predicted=predicted,
    )


def counterfactuals(
    env,
    setpoints,
    *,
    horizon_min: float,
    hold_disturbance: bool,
    envelope: Envelope,
    admission: Admission,
    rows=None,
    bias=None,
) -> list[Counterfactual]:
    """Hold each setpoint (one pair per row) on its row of ``env`` for ``horizon_min`` and
    judge it, never moving ``env``: the gate's fork-and-judge, written once.

    ``env``: a ``ColumnAEnv`` (its one row), a ``ColumnAVectorEnv`` (``rows``, default all)
    or another :class:`~columna_gym.protocols.ForkableEnv` (forked, then held). The feed is
    frozen at its value now (``hold_disturbance``) or follows the scenario. ``bias``: an output
    correction (y_D, x_B) per row added to the compositions before they are judged, when
    ``env`` is a model of the plant rather than the plant (the measured minus the modelled
    compositions, as an offset-free controller's output disturbance)."""
    n_steps = round(horizon_min / STEP_MIN)
    sp = np.asarray(setpoints, float).reshape(-1, 2)
    core = getattr(env, "core", None)
    if isinstance(core, Columns):
        rows = env.core_rows if rows is None else rows
        traj, steps, trips = core.hold(np.asarray(rows, int), sp, n_steps, held=hold_disturbance)
        n_ticks = steps * core.ticks
        dt = core.tick.dt_min
    else:  # another plant with the protocol: fork it, hold the one setpoint
        run = env.fork(hold_disturbance=hold_disturbance).simulate_hold(tuple(sp[0]), n_steps)
        traj, n_ticks, trips = run.traj[None], np.array([run.traj.shape[1]]), [run.trip]
        dt = float(run.t_min[0]) if run.t_min.size else 1.0
    if bias is not None:
        traj = traj.copy()
        b = np.asarray(bias, float).reshape(-1, 2)
        traj[:, _FIELD["y_D"]] += b[:, :1]
        traj[:, _FIELD["x_B"]] += b[:, 1:]
    return judge(traj, n_ticks, trips, envelope, admission, dt_min=dt)


def simulate_counterfactual(env, setpoint: tuple[float, float], **kwargs) -> Counterfactual:
    """:func:`counterfactuals` of one setpoint on a single env."""
    return counterfactuals(env, [setpoint], **kwargs)[0]


def violation_limits(names, t: np.ndarray, admission: Admission) -> np.ndarray:
    """The margin below which each constraint of ``names`` is violated at each time ``t``
    (min into the prediction), (len(names), len(t)): −tolerance, the settling window's
    −band on the purity constraints within it, the noise-aware gate's wider tolerances.
    The gate's fork and the linear filter's prediction are judged by it."""
    names = list(names)
    limit = np.full((len(names), len(t)), -admission.tolerance)
    if admission.settling_min > 0:  # the settling window relaxes the purity bounds
        settle = np.array([n in admission.spec_constraints for n in names])
        window = np.ix_(settle, np.asarray(t) <= admission.settling_min)
        limit[window] = np.minimum(limit[window], -admission.settling_band)  # relaxes only
    for name, tol in admission.tolerances:
        if name in names:
            k = names.index(name)
            limit[k] = np.minimum(limit[k], -tol)
    return limit


def judge(
    traj: np.ndarray,
    n_ticks: np.ndarray,
    trips,
    envelope: Envelope,
    admission: Admission,
    *,
    dt_min: float,
) -> list[Counterfactual]:
    """Margins, first violations and the verdict of R simulated trajectories: ``traj``
    (R, len(TRAJ_FIELDS), T) with the first ``n_ticks[r]`` samples of row r valid (tick
    times ``dt_min`` apart from the fork), ``trips[r]`` its trip or None."""
    R, _, T = traj.shape
    n_ticks = np.asarray(n_ticks, int)
    names = envelope.names
    t = dt_min * np.arange(1, T + 1)
    with np.errstate(invalid="ignore"):
        m = envelope.margin_rows(traj)  # (R, constraints, T)
        if not bool(np.all(n_ticks == T)):  # past a row's trip: never worst, never bad
            m = np.where((np.arange(T)[None, :] < n_ticks[:, None])[:, None, :], m, np.inf)
        worst_m = np.where(n_ticks[:, None] > 0, m.min(axis=2, initial=np.inf), np.nan)
        bad = m < violation_limits(names, t, admission)[None]
    hit = bad.any(axis=2)  # a fork that never ran (T = 0) has no first violation
    first_m = np.where(hit, t[np.argmax(bad, axis=2)], np.nan) if T else np.where(hit, 0.0, np.nan)
    worst = {n: worst_m[:, k] for k, n in enumerate(names)}
    first = {n: first_m[:, k] for k, n in enumerate(names)}
    at = [(tp, round(tp / dt_min) - 1) for tp in PREDICTED_AT_MIN if 0 < round(tp / dt_min) <= T]
    iy, ix = _FIELD["y_D"], _FIELD["x_B"]
    out = []
    for r in range(R):
        margins = {n: float(worst[n][r]) for n in names}
        fv = {n: (None if np.isnan(first[n][r]) else float(first[n][r])) for n in names}
        pred = tuple(
            (tp, float(traj[r, iy, i]), float(traj[r, ix, i])) for tp, i in at if i < n_ticks[r]
        )
        if trips[r] is not None and any(v is not None for v in fv.values()):
            # a named constraint broke before the trip: the block is that constraint's (a
            # revising supervisor is told which), the trip kept beside it
            out.append(replace(verdict(margins, fv, admission.fast_fail_min, pred), trip=trips[r]))
        elif trips[r] is not None:
            last_t = dt_min * n_ticks[r]
            out.append(
                Counterfactual(
                    margins=margins,
                    first_violation_min=fv,
                    violated=True,
                    trigger=INTEGRATION_FAILURE,
                    fast_fail=bool(n_ticks[r] == 0 or last_t <= admission.fast_fail_min),
                    trip=trips[r],
                    predicted=pred,
                )
            )
        else:
            out.append(verdict(margins, fv, admission.fast_fail_min, pred))
    return out
