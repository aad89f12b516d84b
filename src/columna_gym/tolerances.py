"""Named tolerances: what a bare ``1e-9`` meant where it was written."""

__all__ = ["COMPOSITION_TOL", "TIME_TOL_MIN"]

#: Minutes. Times, and ratios of times that must be whole numbers (ticks per step, steps per
#: horizon, samples per step), are compared to this: float sums of 0.05-min ticks drift by ulps.
TIME_TOL_MIN = 1e-9

#: Mole fraction. A composition this far outside [0, 1] is a trip (the integrator's rounding
#: around a pure product stays well inside it).
COMPOSITION_TOL = 1e-9
