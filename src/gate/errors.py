"""The exception tree of ``gate``."""

from __future__ import annotations

__all__ = ["GateConfigurationError", "GateError"]


class GateError(Exception):
    """Base class of every error raised by ``gate``."""


class GateConfigurationError(GateError, ValueError):
    """A gate option is invalid; the message names it and the valid choices."""
