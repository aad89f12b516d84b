"""Supervisors: the protocol, fixed specifications (and, later, the LLM agent and RL)."""

from .base import Supervisor
from .fixed import ConstantSetpoint, FixedSpec

__all__ = ["ConstantSetpoint", "FixedSpec", "Supervisor"]
