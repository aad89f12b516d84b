"""The LLM supervisor (C2): client, prompts, critic, agent, record/replay, local model."""

from .agent import CycleRecord, LLMSupervisor
from .cassette import Cassette, request_key
from .client import PROPOSAL_SCHEMA, ChatClient, Completion
from .critic import Critic, Proposal, Verdict, parse_proposal
from .errors import (
    AgentError,
    CassetteMissError,
    CriticLoopLimitError,
    LLMEndpointUnreachableError,
    LLMError,
    LLMRateLimitError,
    LLMResponseFormatError,
    LLMResponseParseError,
    LLMServerError,
    LLMTimeoutError,
    LocalServerError,
    MissingAPIKeyError,
    MissingBackendConfigError,
    MissingUsageError,
    ReasoningNotSupportedError,
    UnknownReasoningProtocolError,
)
from .families import FAMILIES, ModelFamily, Sampling, family_for
from .prompts import PROMPTS, PromptVersion, get_prompt

__all__ = [
    "FAMILIES",
    "PROMPTS",
    "PROPOSAL_SCHEMA",
    "AgentError",
    "Cassette",
    "CassetteMissError",
    "ChatClient",
    "Completion",
    "Critic",
    "CriticLoopLimitError",
    "CycleRecord",
    "LLMEndpointUnreachableError",
    "LLMError",
    "LLMRateLimitError",
    "LLMResponseFormatError",
    "LLMResponseParseError",
    "LLMServerError",
    "LLMSupervisor",
    "LLMTimeoutError",
    "LocalServerError",
    "MissingAPIKeyError",
    "MissingBackendConfigError",
    "MissingUsageError",
    "ModelFamily",
    "PromptVersion",
    "Proposal",
    "ReasoningNotSupportedError",
    "Sampling",
    "UnknownReasoningProtocolError",
    "Verdict",
    "family_for",
    "get_prompt",
    "parse_proposal",
    "request_key",
]
