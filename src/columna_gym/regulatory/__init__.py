"""Regulatory backends: PI with relay autotuning, and linear MPC, over one compiled tick."""

from .base import RegulatoryBackend, RegulatoryBackendError, RegulatorySettingsError
from .closed_loop import TRAJ_FIELDS, TickSettings
from .mpc import MPC_PRESETS, MPCBackend, MPCSettings, MPCSolveError, mpc_preset
from .pid import C0_GAINS, PIBackend, PISettings
from .relay import (
    RelayResult,
    RelaySettings,
    c0_gains_from_relay,
    relay_test,
    simc,
    simplified_decoupler,
    tyreus_luyben,
)

__all__ = [
    "C0_GAINS",
    "MPC_PRESETS",
    "TRAJ_FIELDS",
    "MPCBackend",
    "MPCSettings",
    "MPCSolveError",
    "PIBackend",
    "PISettings",
    "RegulatoryBackend",
    "RegulatoryBackendError",
    "RegulatorySettingsError",
    "RelayResult",
    "RelaySettings",
    "TickSettings",
    "c0_gains_from_relay",
    "mpc_preset",
    "relay_test",
    "simc",
    "simplified_decoupler",
    "tyreus_luyben",
]
