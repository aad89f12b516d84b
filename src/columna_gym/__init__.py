"""columna-gym: Skogestad's Column A as a Gymnasium benchmark (plant layer)."""

from gymnasium.envs.registration import register, registry

from .column import ColumnA
from .constraints import CONSTRAINT_NAMES, PAPER_ENVELOPE, Constraint, Envelope
from .errors import (
    ColumnaError,
    IntegrationError,
    InvalidInputError,
    NonPhysicalStateError,
    PreStageInfeasibleError,
    SteadyStateError,
)
from .linear import Linearization
from .measurement import Measurement
from .params import NOMINAL_INPUTS, ColumnAParameters, LevelLoops
from .simulator import IntegratorSettings
from .steady_state import PreStage, SteadyStateSettings
from .uncertainty import PlantParameters

__all__ = [
    "CONSTRAINT_NAMES",
    "ENV_ID",
    "NOMINAL_INPUTS",
    "PAPER_ENVELOPE",
    "ColumnA",
    "ColumnAEnv",
    "ColumnAParameters",
    "ColumnAVectorEnv",
    "ColumnaError",
    "Constraint",
    "EnvState",
    "Envelope",
    "IntegrationError",
    "IntegratorSettings",
    "InvalidInputError",
    "LevelLoops",
    "Linearization",
    "Measurement",
    "NonPhysicalStateError",
    "NormalizedSetpointAction",
    "PlantParameters",
    "PreStage",
    "PreStageInfeasibleError",
    "SteadyStateError",
    "SteadyStateSettings",
]
__version__ = "0.1.0"

#: the current env id (the version history is in the ``ColumnAEnv`` docstring)
ENV_ID = "columna/ColumnA-v1"
if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="columna_gym.env:ColumnAEnv",
        vector_entry_point="columna_gym.vector:ColumnAVectorEnv",
    )
if "columna/ColumnA-v0" not in registry:  # kept for reproduction: the v0 reward on a trip
    register(
        id="columna/ColumnA-v0",
        entry_point="columna_gym.env:ColumnAEnv",
        vector_entry_point="columna_gym.vector:ColumnAVectorEnv",
        kwargs={"reward_contract": "v0"},
    )


def __getattr__(name: str):
    # The env pulls in the regulatory layer; import it lazily so the plant stays light.
    if name in ("ColumnAEnv", "EnvState"):
        from . import env

        return getattr(env, name)
    if name == "ColumnAVectorEnv":
        from .vector import ColumnAVectorEnv

        return ColumnAVectorEnv
    if name == "NormalizedSetpointAction":
        from .wrappers import NormalizedSetpointAction

        return NormalizedSetpointAction
    raise AttributeError(name)
