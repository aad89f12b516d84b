"""The contract every regulatory backend meets (PI, linear MPC), over rows of columns."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..errors import ColumnaError
from .batch_block import BlockResult

__all__ = ["RegulatoryBackend", "RegulatoryBackendError", "RegulatorySettingsError"]


class RegulatoryBackendError(ColumnaError):
    """An unknown backend or preset, or a backend that failed to construct or step."""


class RegulatorySettingsError(RegulatoryBackendError, ValueError):
    """A backend's settings (``PISettings``, ``MPCSettings``) out of their domain; a
    ``ValueError`` too, as a bad value is."""


class RegulatoryBackend(Protocol):
    """Turns requested composition setpoint pairs into MVs, tick by tick, for N ≥ 1 columns
    (rows): row i's regulator state is its own; one call steps any subset of rows."""

    name: str

    def reset_row(
        self,
        i: int,
        *,
        x0: np.ndarray,
        mv0: tuple[float, float],
        setpoint: tuple[float, float],
        feed: tuple[float, float, float],
    ) -> None: ...

    def step(
        self,
        rows: np.ndarray,
        X: np.ndarray,
        *,
        requested: np.ndarray,
        feeds: np.ndarray,
        n_ticks: int,
        plant: list[np.ndarray | None] | None = None,
    ) -> BlockResult:
        """Advance ``rows`` ``n_ticks`` ticks from the plant states ``X``; ``plant[r]`` (the
        general tick's ``G_FIELDS``) switches row r to the general tick: the plant's true
        constants and the loops on analyzer values."""
        ...

    def get_row(self, i: int) -> tuple: ...

    def set_row(self, i: int, state: tuple) -> None: ...
