"""The Supervisor protocol: anything that proposes a composition setpoint pair per step."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Supervisor"]


@runtime_checkable
class Supervisor(Protocol):
    """Proposes (y_D, x_B) setpoints in mole fractions from an observation and info dict."""

    name: str

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None: ...

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray: ...
