"""The exception tree of ``columna_gym``: one base class, actionable messages."""

from __future__ import annotations

import numpy as np

__all__ = [
    "ColumnaError",
    "IntegrationError",
    "InvalidInputError",
    "NonPhysicalStateError",
    "PreStageInfeasibleError",
    "SteadyStateError",
]


class ColumnaError(Exception):
    """Base class of every error raised by ``columna_gym``."""


class InvalidInputError(ColumnaError, ValueError):
    """An argument is malformed or outside physics; ``argument`` names it."""

    def __init__(self, argument: str, message: str) -> None:
        self.argument = argument
        super().__init__(f"{argument}: {message}")


class IntegrationError(ColumnaError, RuntimeError):
    """The integrator failed; ``t`` (min) and ``state`` are the last good time and state."""

    def __init__(self, message: str, *, t: float, state: np.ndarray) -> None:
        self.t = float(t)
        self.state = np.array(state, dtype=float, copy=True)
        super().__init__(f"{message} (last good state at t = {self.t:g} min)")


class NonPhysicalStateError(IntegrationError):
    """The trajectory left physics (a holdup ≤ 0 or a composition outside [0, 1]).

    ``t`` and ``state`` are the last grid point that was still physical.
    """


class SteadyStateError(ColumnaError, RuntimeError):
    """No steady state was found to the requested residual; ``residual`` is the best ‖f‖∞."""

    def __init__(self, message: str, *, residual: float) -> None:
        self.residual = float(residual)
        super().__init__(f"{message} (best residual ‖f‖∞ = {self.residual:.3g})")


class PreStageInfeasibleError(ColumnaError):
    """No (LT, VB) in the MV box puts the column on spec at this operating point."""
