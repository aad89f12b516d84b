"""Wrappers for learning agents."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .errors import InvalidInputError

__all__ = [
    "BOX_HIGH",
    "BOX_LOW",
    "NormalizedSetpointAction",
    "check_box",
    "normalized_from_setpoint",
    "setpoint_from_normalized",
]

#: the practical setpoint box around the (0.99, 0.01) spec, (y_D, x_B) mole fraction: its low
#: corner (y_D 0.95, x_B 0.001) and its high one (0.999, 0.05); the learning agents' action
#: box and the archetypes' and the oracle's search box
BOX_LOW = (0.95, 0.001)
BOX_HIGH = (0.999, 0.05)


def setpoint_from_normalized(action, low, high) -> np.ndarray:
    """Actions in [-1, 1]² (one pair or rows of them; clipped) as setpoints in the sub-box
    [low, high], mole fraction, float32: the map of :class:`NormalizedSetpointAction`."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    return (low + (a + 1.0) * 0.5 * (high - low)).astype(np.float32)


def normalized_from_setpoint(setpoint, low, high) -> np.ndarray:
    """The inverse of :func:`setpoint_from_normalized` (not clipped), float32."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    a = np.asarray(setpoint, np.float64)
    return (2.0 * (a - low) / (high - low) - 1.0).astype(np.float32)


def check_box(low, high) -> tuple[np.ndarray, np.ndarray]:
    """A setpoint box's corners (y_D, x_B) as float64 arrays: finite, 0 <= low < high <= 1."""
    lo, hi = np.asarray(low, np.float64), np.asarray(high, np.float64)
    ok = lo.shape == hi.shape == (2,) and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    if not (ok and np.all(lo < hi) and lo.min() >= 0 and hi.max() <= 1):
        raise InvalidInputError("low/high", f"need 0 <= low < high <= 1, got {low}, {high}")
    return lo, hi


class NormalizedSetpointAction(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Maps an action in [-1, 1]² affinely onto a practical setpoint sub-box.

    Args:
        env: a ``columna/ColumnA-v1`` env (or a wrapper of one).
        low, high: corners of the sub-box (y_D, x_B) in mole fractions; default
            y_D ∈ [0.95, 0.999], x_B ∈ [0.001, 0.05], around the (0.99, 0.01) spec.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        low: tuple[float, float] = BOX_LOW,
        high: tuple[float, float] = BOX_HIGH,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, low=low, high=high)  # its spec
        super().__init__(env)
        self.low, self.high = check_box(low, high)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def action(self, action) -> np.ndarray:
        return setpoint_from_normalized(action, self.low, self.high)

    def reverse_action(self, action) -> np.ndarray:
        return normalized_from_setpoint(action, self.low, self.high)
