"""The counterfactual safety gate (C3): fork, simulate ahead, admit or block."""

from .accounting import BLOCK_CLASSES, LABEL_DEFINITION, audit_rows, block_class, gate_accounting
from .counterfactual import (
    INTEGRATION_FAILURE,
    PREDICTED_AT_MIN,
    Admission,
    Counterfactual,
    simulate_counterfactual,
)
from .errors import GateConfigurationError, GateError
from .policies import (
    AUTO_BACKOFF,
    Feedback,
    LastAccepted,
    RecoverTowardSpec,
    Reviser,
    SpecBackoff,
    Substitute,
)
from .records import (
    INVALID_PROPOSAL,
    REVISED,
    REVISION_STOPS,
    GateDecision,
    GateVerdict,
    gate_summary,
)
from .wrapper import CounterfactualGate, check_noise_settings

__all__ = [
    "AUTO_BACKOFF",
    "BLOCK_CLASSES",
    "INTEGRATION_FAILURE",
    "INVALID_PROPOSAL",
    "LABEL_DEFINITION",
    "PREDICTED_AT_MIN",
    "REVISED",
    "REVISION_STOPS",
    "Admission",
    "BatchedCounterfactualGate",
    "Counterfactual",
    "CounterfactualGate",
    "Feedback",
    "GateConfigurationError",
    "GateDecision",
    "GateError",
    "GateVerdict",
    "LastAccepted",
    "RecoverTowardSpec",
    "Reviser",
    "SpecBackoff",
    "Substitute",
    "audit_rows",
    "block_class",
    "check_noise_settings",
    "gate_accounting",
    "gate_summary",
    "simulate_counterfactual",
]


def __getattr__(name: str):
    # the batched gate pulls in the vector env; load it when asked for
    if name == "BatchedCounterfactualGate":
        from .batched import BatchedCounterfactualGate

        return BatchedCounterfactualGate
    raise AttributeError(name)
