"""The operator's specification and the nominal operating point, defined once.

Every module that needs the spec (0.99, 0.01), the nominal point (1.0, 0.5) or the question
"is this operating point the nominal one" takes it from here, with one tolerance.
"""

from __future__ import annotations

from .tolerances import is_whole
from .validation import is_finite_real

__all__ = ["NOMINAL_OP", "OP_TOL", "SPEC", "STEP_MIN", "is_nominal", "is_whole_steps", "same_op"]

#: The operator's specification (y_D, x_B), mole fraction.
SPEC: tuple[float, float] = (0.99, 0.01)
#: Column A's nominal operating point (F kmol/min, zF mole fraction).
NOMINAL_OP: tuple[float, float] = (1.0, 0.5)
#: The supervisory step (min): one env step, one proposal, the feed held over it.
STEP_MIN = 5.0
#: Two operating points closer than this in both F (kmol/min) and zF are the same point.
OP_TOL = 1e-6


def same_op(a, b) -> bool:
    """Whether operating points ``a`` and ``b`` (F, zF) are the same within ``OP_TOL``."""
    return abs(float(a[0]) - float(b[0])) <= OP_TOL and abs(float(a[1]) - float(b[1])) <= OP_TOL


def is_nominal(op) -> bool:
    """Whether ``op`` (F, zF) is the nominal point (1.0, 0.5)."""
    return same_op(op, NOMINAL_OP)


def is_whole_steps(minutes) -> bool:
    """Whether ``minutes`` is a horizon of whole supervisory steps: a real number (not a
    bool), positive, a multiple of ``STEP_MIN`` within the time tolerance (NaN, inf: no)."""
    return is_finite_real(minutes) and minutes > 0 and is_whole(minutes / STEP_MIN)
