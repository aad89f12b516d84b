"""The LLM supervisor's error taxonomy (SPEC §8.6), under one base class.

Every message is actionable and none contains the API key.
"""

from __future__ import annotations

__all__ = [
    "AgentError",
    "CassetteCorruptError",
    "CassetteMissError",
    "CriticLoopLimitError",
    "EndpointConfigError",
    "EndpointOutageError",
    "LLMEndpointUnreachableError",
    "LLMError",
    "LLMRateLimitError",
    "LLMResponseFormatError",
    "LLMResponseParseError",
    "LLMServerError",
    "LLMTimeoutError",
    "LocalServerError",
    "MissingAPIKeyError",
    "MissingBackendConfigError",
    "MissingUsageError",
    "ReasoningNotSupportedError",
    "RecordingMismatchError",
    "UnknownEndpointError",
    "UnknownReasoningProtocolError",
]


class LLMError(Exception):
    """Base class of every error raised by ``supervisors.llm``."""


AgentError = LLMError  # the reference implementation's name for the base


class LLMEndpointUnreachableError(LLMError):
    """A transport failure (connect, read, timeout) on the single attempt; names the URL."""


class EndpointOutageError(LLMError):
    """An endpoint down for longer than the sweep's maximum outage, or down and never
    answered: the sweep stops (its finished groups stored) instead of failing cells."""


class LLMTimeoutError(LLMEndpointUnreachableError):
    """The single attempt timed out (connect, read, write or pool)."""


class LLMServerError(LLMError):
    """HTTP status ≥ 400; carries ``status``, the first 500 characters of the body, and the
    server's ``Retry-After`` in seconds (``None`` when absent or unreadable)."""

    def __init__(
        self, message: str, *, status: int, body: str, retry_after_s: float | None = None
    ) -> None:
        self.status = status
        self.body = body[:500]
        self.retry_after_s = retry_after_s
        self.attempts = 1
        super().__init__(f"{message}: HTTP {status}: {self.body}")

    def __reduce__(self):  # keep the fields across processes (Ray, the local pool)
        return (rebuilt, (type(self), self.args, self.__dict__))


class LLMRateLimitError(LLMServerError):
    """HTTP 429 (a retryable infrastructure failure for sweeps)."""


def rebuilt(cls, args, state):
    """An error of class ``cls`` with these ``args`` and fields, its ``__init__`` skipped (a
    pickled one across processes, a recorded one on replay)."""
    exc = cls.__new__(cls)
    Exception.__init__(exc, *args)
    exc.__dict__.update(state)
    return exc


class LLMResponseFormatError(LLMError):
    """The body is not JSON, or ``choices[0].message.content`` is missing, null or empty.

    ``prompt_tokens`` / ``completion_tokens``: what the reply's ``usage`` billed (0 when it
    gave none): a reply without content is paid for all the same."""

    prompt_tokens = 0
    completion_tokens = 0


class MissingUsageError(LLMError):
    """The ``usage`` block, or its prompt/completion token counts, is missing (or a count is
    not a non-negative integer)."""


class LLMResponseParseError(LLMError):
    """No JSON object in the content, invalid JSON, or a proposal of the wrong shape."""


class MissingAPIKeyError(LLMError):
    """An endpoint that needs a key was configured without one."""


class MissingBackendConfigError(LLMError):
    """Required configuration (base URL, model) is missing; lists every missing name."""


class EndpointConfigError(LLMError):
    """An endpoint spec that cannot work: no scheme, no model, a bad endpoints file."""


class UnknownEndpointError(EndpointConfigError):
    """``--llm NAME`` names no table of the endpoints file; the message lists the valid ones."""


class RecordingMismatchError(EndpointConfigError):
    """A ``--record`` directory holds the transcripts of other endpoints (another model or
    sampling): recording into it would leave tapes its ``endpoints.json`` does not describe."""


class UnknownReasoningProtocolError(LLMError):
    """The model id matches no known family; pass ``family=`` explicitly."""


class ReasoningNotSupportedError(LLMError):
    """A reasoning-on setting was asked of a family without a reasoning switch."""


class CriticLoopLimitError(LLMError):
    """The revision budget was exhausted with no previously accepted target to escalate to."""


class CassetteMissError(LLMError):
    """Replay mode found no recorded response for a request (no live call is made)."""


class CassetteCorruptError(LLMError):
    """A cassette line before its last is not a recorded exchange (a last line cut short by
    a kill mid-write is dropped instead); names the file and the line."""


class LocalServerError(LLMError):
    """The embedded llama.cpp server could not be started or did not become ready."""
