"""Plant uncertainty: the true column's physical constants, which the regulatory layer (and
any model-based supervisor or gate) does not know.

:class:`PlantParameters` holds the constants that may differ from Column A's nominal values;
the env takes them as ``plant_params=`` or per episode as the reset option ``"params"`` (a
dict of some of them, or ``"random"``: a draw from :data:`RANDOM_SPREAD` with the env's seeded
generator). The plant then integrates with them while the PI loops keep their tuning and the
MPC its nominal linearization: plant-model mismatch is the point.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from .errors import InvalidInputError
from .params import ColumnAParameters
from .validation import is_finite_real

__all__ = ["PARAM_RANGES", "RANDOM_SPREAD", "PlantParameters"]

_NOM = ColumnAParameters()

#: Physical range of each constant (inclusive), beyond which the column is no longer the
#: same kind of plant: alpha ≤ 1 separates nothing; a zero time constant or holdup is no tray.
PARAM_RANGES = {
    "alpha": (1.05, 3.0),  # relative volatility, -
    "tau_L": (0.005, 0.5),  # liquid hydraulic time constant, min
    "M0": (0.1, 2.0),  # nominal tray holdup, kmol
    "qF": (0.0, 1.0),  # feed liquid fraction, - (<1: partly vapour)
}

#: ``params="random"``: independent uniform draws, nominal ± these relative spreads
#: (qF: up to 0.1 below the saturated-liquid 1.0, absolute).
RANDOM_SPREAD = {"alpha": 0.03, "tau_L": 0.2, "M0": 0.1, "qF": 0.1}


@dataclass(frozen=True, kw_only=True)
class PlantParameters:
    """The true plant's constants (defaults: Column A's nominal values).

    Attributes:
        alpha: relative volatility, -.
        tau_L: liquid hydraulic time constant of every tray, min.
        M0: tray holdup at the nominal liquid flow (the hydraulics' reference), kmol.
        qF: the feed's liquid fraction the plant receives (the scenarios and the regulatory
            layer assume 1.0, saturated liquid).
    """

    alpha: float = _NOM.alpha
    tau_L: float = _NOM.tau_L
    M0: float = _NOM.M0
    qF: float = _NOM.qF0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            lo, hi = PARAM_RANGES[f.name]
            if not (is_finite_real(v) and lo <= v <= hi):
                raise InvalidInputError(
                    f"params.{f.name}", f"{v!r} is outside its physical range [{lo:g}, {hi:g}]"
                )
            object.__setattr__(self, f.name, float(v))  # numpy's scalars too: one type

    @property
    def nominal(self) -> bool:
        """Column A exactly (the default path, bit for bit)."""
        return self == _COLUMN_A

    def column_parameters(self) -> ColumnAParameters:
        """The :class:`ColumnAParameters` of this plant (for its steady states)."""
        return ColumnAParameters(alpha=self.alpha, tau_L=self.tau_L, M0=self.M0)

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def parse(cls, value, rng: np.random.Generator | None = None) -> PlantParameters:
        """A :class:`PlantParameters`, a dict of some constants (the rest nominal),
        ``"random"`` (needs ``rng``) or ``None`` (the nominal plant)."""
        if value is None:
            return cls()
        if isinstance(value, PlantParameters):
            return value
        if isinstance(value, str):
            if value != "random":
                raise InvalidInputError("params", f"{value!r}; valid: a dict or 'random'")
            if rng is None:
                raise InvalidInputError("params", "'random' needs the env's generator")
            return cls.draw(rng)
        if not isinstance(value, dict):
            raise InvalidInputError(
                "params", f"expected a dict, 'random' or PlantParameters, got {value!r}"
            )
        unknown = sorted(set(value) - set(PARAM_RANGES))
        if unknown:
            raise InvalidInputError(
                "params", f"unknown parameter(s) {unknown}; valid: {', '.join(PARAM_RANGES)}"
            )
        try:
            vals = {k: float(v) for k, v in value.items()}
        except (TypeError, ValueError):
            raise InvalidInputError("params", f"values must be numbers, got {value!r}") from None
        return cls(**vals)

    @classmethod
    def draw(cls, rng: np.random.Generator) -> PlantParameters:
        """Independent uniform draws within :data:`RANDOM_SPREAD` of the nominal values."""
        nom = cls().as_dict()
        out = {}
        for name in ("alpha", "tau_L", "M0", "qF"):  # a fixed order: the same draws per seed
            spread = RANDOM_SPREAD[name]
            if name == "qF":
                out[name] = float(rng.uniform(nom[name] - spread, nom[name]))
            else:
                out[name] = float(nom[name] * rng.uniform(1 - spread, 1 + spread))
        return cls(**out)

    def tick_vector(self) -> np.ndarray:
        """The plant part of the general tick's ``G_FIELDS`` (alpha, tau_L, M0, qF_plant)."""
        return np.array([self.alpha, self.tau_L, self.M0, self.qF], float)


#: Column A's constants (compared against on every step: built once)
_COLUMN_A = PlantParameters()
