"""Named tolerances: what a bare ``1e-9`` meant where it was written."""

from __future__ import annotations

import math

__all__ = ["COMPOSITION_TOL", "TIME_TOL_MIN", "is_whole"]

#: Minutes. Times, and ratios of times that must be whole numbers (ticks per step, steps per
#: horizon, samples per step), are compared to this: float sums of 0.05-min ticks drift by ulps.
TIME_TOL_MIN = 1e-9

#: Mole fraction. A composition this far outside [0, 1] is a trip (the integrator's rounding
#: around a pure product stays well inside it).
COMPOSITION_TOL = 1e-9


def is_whole(ratio: float) -> bool:
    """Whether a ratio of times (ticks per step, steps per horizon, ...) is a whole number
    within ``TIME_TOL_MIN`` (False for NaN and ±inf)."""
    return math.isfinite(ratio) and abs(ratio - round(ratio)) <= TIME_TOL_MIN
