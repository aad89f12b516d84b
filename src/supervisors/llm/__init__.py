"""The LLM supervisor (C2): client, prompts, critic, agent, record/replay, local model.

Every error of :mod:`.errors` is exported here too (``LLMError`` is the base of the tree).
"""

from . import errors
from .agent import CycleRecord, LLMSupervisor
from .cassette import Cassette, request_key
from .client import PROPOSAL_SCHEMA, ChatClient, Completion
from .critic import Critic, Proposal, Verdict, parse_proposal
from .errors import *  # noqa: F403
from .families import FAMILIES, ModelFamily, Sampling, family_for
from .prompts import PROMPTS, PromptVersion, get_prompt

__all__ = [
    "FAMILIES",
    "PROMPTS",
    "PROPOSAL_SCHEMA",
    "Cassette",
    "ChatClient",
    "Completion",
    "Critic",
    "CycleRecord",
    "LLMSupervisor",
    "ModelFamily",
    "PromptVersion",
    "Proposal",
    "Sampling",
    "Verdict",
    "family_for",
    "get_prompt",
    "parse_proposal",
    "request_key",
]
__all__ += errors.__all__
