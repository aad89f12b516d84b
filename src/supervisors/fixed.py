"""Fixed-specification supervisors (C0 and C1 are the regulatory layer under one of these)."""

from __future__ import annotations

import numpy as np

from columna_gym.spec import SPEC

__all__ = ["ConstantSetpoint", "FixedSpec"]


class FixedSpec:
    """Proposes the operator's target as the scenario schedules it (``info["next_target"]``).

    This is what a fixed-spec configuration does: (0.99, 0.01) throughout, or the 0.995 step
    of the setpoint-tracking arm.
    """

    name = "fixed_spec"

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        self._next = None if info is None else info.get("next_target")

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        target = info.get("next_target", self._next)
        if target is None:
            raise KeyError("FixedSpec needs info['next_target'] from columna/ColumnA-v1")
        return np.asarray(target, dtype=np.float32)


class ConstantSetpoint:
    """Always proposes the same pair (y_D, x_B)."""

    def __init__(self, setpoint: tuple[float, float] = SPEC, *, name: str = "constant") -> None:
        sp = np.asarray(setpoint, dtype=np.float64)
        if sp.shape != (2,) or not np.all(np.isfinite(sp)) or sp.min() < 0 or sp.max() > 1:
            raise ValueError(f"setpoint={setpoint!r}: two mole fractions in [0, 1] (y_D, x_B)")
        self.setpoint = sp.astype(np.float32)
        self.name = name

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        return None

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return self.setpoint.copy()
