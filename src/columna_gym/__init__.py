"""columna-gym: Skogestad's Column A as a Gymnasium benchmark (plant layer)."""

from .column import ColumnA
from .errors import (
    ColumnaError,
    IntegrationError,
    InvalidInputError,
    NonPhysicalStateError,
    PreStageInfeasibleError,
    SteadyStateError,
)
from .linear import Linearization
from .params import NOMINAL_INPUTS, ColumnAParameters, LevelLoops
from .simulator import IntegratorSettings
from .steady_state import PreStage, SteadyStateSettings

__all__ = [
    "NOMINAL_INPUTS",
    "ColumnA",
    "ColumnAParameters",
    "ColumnaError",
    "IntegrationError",
    "IntegratorSettings",
    "InvalidInputError",
    "LevelLoops",
    "Linearization",
    "NonPhysicalStateError",
    "PreStage",
    "PreStageInfeasibleError",
    "SteadyStateError",
    "SteadyStateSettings",
]
__version__ = "0.1.0"
