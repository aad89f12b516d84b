"""Measurement and plant conditions of an episode beyond the paper's exact column: named
bundles of the env's ``measurement=`` and ``plant_params=`` arguments, one definition for the
sweeps (``robust16``) and for training (``RLTrainSettings.condition``)."""

from __future__ import annotations

from .measurement import Measurement

__all__ = ["ANALYZER", "CONDITIONS", "UnknownConditionError", "condition_kwargs"]

#: Measurement and plant conditions beyond the paper's exact, noise-free column (the
#: ``robust16`` suite): the analyzers of a real column — a sample a minute, a 2-minute dead
#: time, Gaussian noise of σ = (5e-4, 2e-4) mole fraction on (y_D, x_B), the PI loops on
#: those samples — and, under ``robust``, a plant drawn around Column A
#: (``columna_gym.uncertainty.RANDOM_SPREAD``). All seeded by the cell's seed: every cell of
#: one seed meets the same drawn plant (3 seeds, 3 plants, each crossed with the grid).
ANALYZER = {"noise_std": (5e-4, 2e-4), "sample_min": 1.0, "dead_time_min": 2.0}
CONDITIONS = ("exact", "analyzer", "robust")


class UnknownConditionError(ValueError):
    """A condition name that does not exist; lists the valid ones."""


def condition_kwargs(condition: str, backend: str) -> dict:
    """The env keyword arguments of a condition for a backend (the PI loops control on the
    analyzers; the MPC on the full state, as it must)."""
    if condition not in CONDITIONS:
        raise UnknownConditionError(
            f"unknown condition {condition!r}; valid: {', '.join(CONDITIONS)}"
        )
    if condition == "exact":
        return {}
    reg = "analyzer" if backend == "pid" else "true"
    kw: dict = {"measurement": Measurement(**ANALYZER, regulatory=reg)}
    if condition == "robust":
        kw["plant_params"] = "random"
    return kw
