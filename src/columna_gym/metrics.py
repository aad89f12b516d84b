"""KPIs of SPEC §6: the right-endpoint IAE and the per-run KPI set of the baselines."""

from __future__ import annotations

import numpy as np

from .spec import SPEC

__all__ = ["FAILED_KPIS", "iae", "run_kpis", "settling_time"]


def iae(
    y_D: np.ndarray,
    x_B: np.ndarray,
    target_y: np.ndarray | float,
    target_x: np.ndarray | float,
    dt_min: float | np.ndarray,
) -> float | np.ndarray:
    """Σ_k (|y_D(t_{k+1}) − y*_k| + |x_B(t_{k+1}) − x*_k|)·Δt (mole fraction·min).

    ``y_D``/``x_B`` are the samples at the ends of the ticks, the targets those applied
    during each tick (right-endpoint rectangle rule, SPEC §6.1), ``dt_min`` one tick's length
    or each tick's. Over the last axis: a float for one trajectory, an array for rows of them
    (targets broadcast, e.g. (R, 1)).
    """
    out = np.sum((np.abs(y_D - target_y) + np.abs(x_B - target_x)) * dt_min, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def settling_time(
    t: np.ndarray,
    y_D: np.ndarray,
    x_B: np.ndarray,
    *,
    onset_min: float = 5.0,
    band: float = 5e-4,
    window_min: float = 5.0,
) -> float:
    """Minutes after onset from which both outputs stay within ``band`` of their final
    values (mean of the last 5 % of samples) for ``window_min``; ``inf`` if never."""
    tail = int(0.95 * len(t))
    inside = (np.abs(y_D - y_D[tail:].mean()) <= band) & (np.abs(x_B - x_B[tail:].mean()) <= band)
    inside &= t >= onset_min
    for k in np.nonzero(inside)[0]:
        end = int(np.searchsorted(t, t[k] + window_min, side="right"))
        if end >= len(t):
            return float("inf")
        if inside[k:end].all():
            return float(t[k] - onset_min)
    return float("inf")


#: the KPIs of a run that did not finish (SPEC §6.1: it tripped, a gate ended it, or no step
#: completed): whatever it did before failing scores nothing
FAILED_KPIS = {
    "iae": float("inf"),
    "specific_energy": float("inf"),
    "light_yield": 0.0,
    "violations": -1,
    "settling_time_min": float("inf"),
    "mv_activity": float("inf"),
}


def run_kpis(
    *,
    t: np.ndarray,
    y_D: np.ndarray,
    x_B: np.ndarray,
    LT: np.ndarray,
    VB: np.ndarray,
    D: np.ndarray,
    F: np.ndarray,
    zF: np.ndarray,
    sp_y: np.ndarray,
    sp_x: np.ndarray,
    onset_min: float = 5.0,
    spec: tuple[float, float] = SPEC,
) -> dict[str, float]:
    """The reference KPI set of one run.

    ``t``, ``y_D``, ``x_B`` have n + 1 samples (including t0); the per-tick arrays (MVs, D,
    feed, applied setpoints) have n.
    """
    dt = np.diff(t)
    return {
        "iae": iae(y_D[1:], x_B[1:], sp_y, sp_x, dt),
        "specific_energy": float(np.sum(VB * dt) / np.sum(D * dt)),
        "light_yield": float(np.sum(D * y_D[1:] * dt) / np.sum(F * zF * dt)),
        "violations": int(np.sum((y_D < spec[0]) | (x_B > spec[1]))),
        "settling_time_min": settling_time(t, y_D, x_B, onset_min=onset_min),
        "mv_activity": float(np.sum(np.abs(np.diff(LT))) + np.sum(np.abs(np.diff(VB)))),
    }
