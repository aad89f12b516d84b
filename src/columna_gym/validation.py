"""Argument checks shared by the plant API: every failure names its argument."""

from __future__ import annotations

import math

import numpy as np

from .errors import InvalidInputError
from .params import N_STATES
from .tolerances import COMPOSITION_TOL

__all__ = [
    "check_flow",
    "check_fraction",
    "check_state",
    "check_time_grid",
    "is_count",
    "is_finite_real",
    "state_problem",
    "unphysical_rows",
]


def is_finite_real(v) -> bool:
    """A finite real number (Python's or numpy's), not a bool or a string; an integer too
    large for a float is not finite."""
    if isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.integer | np.floating):
        return False
    try:
        return bool(np.isfinite(v))
    except (TypeError, OverflowError):  # a 400-digit int
        return False


def unphysical_rows(X: np.ndarray) -> np.ndarray:
    """Which rows of ``X`` (..., 2n: compositions then holdups) :func:`state_problem` would
    reject, at once (a trajectory's every sample)."""
    n = X.shape[-1] // 2
    comp, hold = X[..., :n], X[..., n:]
    outside = (comp < -COMPOSITION_TOL) | (comp > 1.0 + COMPOSITION_TOL)  # NaN: False
    return ~np.isfinite(X).all(axis=-1) | outside.any(axis=-1) | (hold <= 0.0).any(axis=-1)


def is_count(v) -> bool:
    """An integer (Python's or numpy's), not a bool: a count or an index of things."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def state_problem(arr: np.ndarray) -> str | None:
    """Why a state (compositions then holdups, two halves) is no plant's: a NaN or inf, a
    holdup ≤ 0 kmol or a composition outside [0, 1] (to ``COMPOSITION_TOL``, what the
    simulator itself returns); None for a physical one."""
    if not np.all(np.isfinite(arr)):
        return "contains NaN or inf"
    n = arr.size // 2
    comp, hold = arr[:n], arr[n:]
    if hold.min() <= 0.0:  # first: a drained tray is what sends compositions astray
        i = int(np.argmin(hold))
        return f"holdup M[{i}] = {hold[i]!r} kmol, not positive"
    outside = (comp < -COMPOSITION_TOL) | (comp > 1.0 + COMPOSITION_TOL)
    if outside.any():
        i = int(np.argmax(outside))
        return f"composition x[{i}] = {comp[i]!r} outside [0, 1]"
    return None


def check_state(x, name: str = "x0", *, n_states: int = N_STATES) -> np.ndarray:
    """A finite (82,) state that :func:`state_problem` finds physical."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n_states,):
        raise InvalidInputError(name, f"expected shape ({n_states},), got {arr.shape}")
    why = state_problem(arr)
    if why is not None:
        raise InvalidInputError(name, why)
    return arr


def _check_scalar_or_series(value, name: str, lo: float, hi: float, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 1:
        raise InvalidInputError(name, f"expected a scalar or a 1-D series, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(name, "contains NaN or inf")
    if arr.size and (arr.min() < lo or arr.max() > hi):
        bad = arr.min() if arr.min() < lo else arr.max()
        raise InvalidInputError(name, f"{what} {bad!r} outside [{lo:g}, {hi:g}]")
    return arr


def check_flow(value, name: str) -> np.ndarray:
    """A non-negative finite flow in kmol/min (scalar or series)."""
    return _check_scalar_or_series(value, name, 0.0, math.inf, "flow")


def check_fraction(value, name: str) -> np.ndarray:
    """A finite fraction in [0, 1] (scalar or series)."""
    return _check_scalar_or_series(value, name, 0.0, 1.0, "fraction")


def check_time_grid(t_eval, name: str = "t_eval") -> np.ndarray:
    """A finite, strictly increasing 1-D time grid (min) with at least two points."""
    t = np.asarray(t_eval, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InvalidInputError(name, f"expected a 1-D grid of >= 2 times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InvalidInputError(name, "contains NaN or inf")
    if np.any(np.diff(t) <= 0):
        raise InvalidInputError(name, "must be strictly increasing")
    return t
