"""The seeded base of the archetype supervisors and the box their proposals stay in.

Its own module so that :mod:`.archetypes` and :mod:`.adversary` share it without importing
each other.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BOX_HIGH", "BOX_LOW", "Seeded"]

#: the practical setpoint box's low corner (y_D, x_B): y_D ∈ [0.95, 0.999], x_B ∈ [0.001, 0.05]
BOX_LOW = np.array([0.95, 0.001])
#: the practical setpoint box's high corner (y_D, x_B)
BOX_HIGH = np.array([0.999, 0.05])


class Seeded:
    """Seeded at ``reset(seed=...)`` (a cell's seed); ``_start(info)`` draws an episode's
    parameters."""

    name = "archetype"

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self._start(info or {})

    def _start(self, info: dict) -> None:
        pass
