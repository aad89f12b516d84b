"""The contract every regulatory backend meets (PI, linear MPC)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import ColumnaError

__all__ = ["RegulatoryBackend", "RegulatoryBackendError", "StepOutput"]


class RegulatoryBackendError(ColumnaError):
    """An unknown backend or preset, or a backend that failed to construct or step."""


@dataclass(frozen=True, kw_only=True, eq=False)
class StepOutput:
    """What a backend returns for one supervisory step.

    Attributes:
        x: plant state at the step's end (82).
        traj: per-tick rows, shape (len(TRAJ_FIELDS), n_ticks) (see ``closed_loop``).
        solves: QP solves made during the step (0 for PI).
    """

    x: np.ndarray
    traj: np.ndarray
    solves: int = 0


class RegulatoryBackend(Protocol):
    """Turns a requested composition setpoint pair into MVs, tick by tick, for one step."""

    name: str

    def reset(
        self,
        *,
        x0: np.ndarray,
        mv0: tuple[float, float],
        setpoint: tuple[float, float],
        feed: tuple[float, float, float],
        new_episode: bool = True,
    ) -> None: ...

    def step(
        self,
        x: np.ndarray,
        *,
        requested: tuple[float, float],
        feed: tuple[float, float, float],
        n_ticks: int,
        plant: np.ndarray | None = None,
    ) -> StepOutput:
        """Advance ``n_ticks``; ``plant`` (the general tick's ``G_FIELDS``) switches to the
        general tick: the plant's true constants and the loops on analyzer values."""
        ...

    def get_state(self) -> tuple: ...

    def set_state(self, state: tuple) -> None: ...
