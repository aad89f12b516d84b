"""The seeded base of the archetype supervisors and the box their proposals stay in.

Its own module so that :mod:`.archetypes` and :mod:`.adversary` share it without importing
each other.
"""

from __future__ import annotations

import numpy as np

from columna_gym import wrappers

__all__ = ["BOX_HIGH", "BOX_LOW", "Seeded"]

#: the practical setpoint box (``columna_gym.wrappers``: y_D ∈ [0.95, 0.999], x_B ∈ [0.001,
#: 0.05]) as arrays, its low and high corners (y_D, x_B)
BOX_LOW, BOX_HIGH = np.array(wrappers.BOX_LOW), np.array(wrappers.BOX_HIGH)


class Seeded:
    """Seeded at ``reset(seed=...)`` (a cell's seed); ``_start(info)`` draws an episode's
    parameters."""

    name = "archetype"

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self._start(info or {})

    def _start(self, info: dict) -> None:
        pass
