"""OpenAI Chat Completions over httpx: sync and async, fail-fast, one attempt, no fallback."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from typing import Any

import httpx

from .errors import (
    LLMEndpointUnreachableError,
    LLMRateLimitError,
    LLMResponseFormatError,
    LLMServerError,
    LLMTimeoutError,
    MissingAPIKeyError,
    MissingBackendConfigError,
    MissingUsageError,
)
from .families import ModelFamily, family_for

__all__ = [
    "ENV_API_KEY",
    "ENV_BASE_URL",
    "ENV_MODEL",
    "PROPOSAL_SCHEMA",
    "ChatClient",
    "Completion",
]

ENV_BASE_URL, ENV_MODEL, ENV_API_KEY = (
    "COLUMNA_LLM_BASE_URL",
    "COLUMNA_LLM_MODEL",
    "COLUMNA_LLM_API_KEY",
)

#: The JSON contract of one proposal (SPEC §8.4).
PROPOSAL_SCHEMA = {
    "type": "object",
    "properties": {
        "y_D_target": {"type": "number"},
        "x_B_target": {"type": "number"},
        "rationale": {"type": "string"},
    },
    "required": ["y_D_target", "x_B_target", "rationale"],
    "additionalProperties": False,
}


@dataclass(frozen=True, kw_only=True)
class Completion:
    """One chat completion: the text, the server's accounting and the round trip."""

    content: str
    reasoning: str | None
    finish_reason: str | None
    prompt_tokens: int
    completion_tokens: int
    latency_s: float
    model: str
    request_hash: str = ""
    raw: dict = field(default_factory=dict, repr=False)


class ChatClient:
    """A Chat Completions client for any OpenAI-compatible endpoint.

    Args:
        base_url: e.g. ``http://127.0.0.1:8080/v1``; default ``$COLUMNA_LLM_BASE_URL``.
        model: model id; default ``$COLUMNA_LLM_MODEL``.
        api_key: bearer token; default ``$COLUMNA_LLM_API_KEY``. Never logged or shown.
        require_api_key: raise at construction when no key is set (hosted endpoints).
        family: model family name (default: chosen by model-id prefix).
        timeout_s: one overall timeout per request (connect, read, write, pool).
        seed: passed in the request body (servers may ignore it).
        provider: OpenRouter routing, e.g. ``{"order": ["novita"]}``; ``allow_fallbacks``
            is always sent as false (fail-fast: no other provider).
        transport: an ``httpx`` transport (``MockTransport`` in tests).
        cassette: a :class:`~supervisors.llm.cassette.Cassette` to record or replay.
    """

    def __init__(
        self,
        *,
        base_url: str | None = None,
        model: str | None = None,
        api_key: str | None = None,
        require_api_key: bool = False,
        family: str | None = None,
        timeout_s: float = 180.0,
        seed: int | None = None,
        provider: dict | None = None,
        transport: httpx.BaseTransport | None = None,
        async_transport: httpx.AsyncBaseTransport | None = None,
        cassette: Any | None = None,
    ) -> None:
        base_url = base_url or os.environ.get(ENV_BASE_URL)
        model = model or os.environ.get(ENV_MODEL)
        missing = [
            n
            for n, v in (
                (f"base_url / ${ENV_BASE_URL}", base_url),
                (f"model / ${ENV_MODEL}", model),
            )
            if not v
        ]
        if missing:
            raise MissingBackendConfigError("missing LLM configuration: " + ", ".join(missing))
        key = api_key if api_key is not None else os.environ.get(ENV_API_KEY, "")
        if require_api_key and not key:
            raise MissingAPIKeyError(f"an API key is required: pass api_key= or set ${ENV_API_KEY}")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.family: ModelFamily = family_for(model, family)
        self.seed = seed
        if provider is None and "openrouter.ai" in self.base_url:
            provider = {}  # a router: pin what is asked, never fall back to another provider
        self.provider = provider
        self.timeout_s = timeout_s
        self._key = key
        self.cassette = cassette
        headers = {"Content-Type": "application/json"}
        if key:
            headers["Authorization"] = f"Bearer {key}"
        self._http = httpx.Client(timeout=timeout_s, transport=transport, headers=headers)
        self._async_transport = async_transport
        self._headers = headers

    def __repr__(self) -> str:  # never the key
        return (
            f"ChatClient(base_url={self.base_url!r}, model={self.model!r}, "
            f"family={self.family.name!r}, api_key={'***' if self._key else None})"
        )

    # -- request ---------------------------------------------------------------------------
    def request_body(self, messages: list[dict], *, reasoning: bool) -> dict:
        """The JSON body for ``messages`` (pinned sampling, protocol fields, routing)."""
        fam = self.family
        msgs = [dict(m) for m in messages]
        prefix = fam.system_prefix(reasoning=reasoning)
        if prefix and msgs and msgs[0]["role"] == "system":
            msgs[0]["content"] = prefix + msgs[0]["content"]
        body: dict[str, Any] = {
            "model": self.model,
            "messages": msgs,
            "temperature": fam.temperature,
            "top_p": fam.top_p,
            "max_tokens": fam.max_tokens[1 if reasoning else 0],
        }
        if self.seed is not None:
            body["seed"] = self.seed
        if fam.json_schema:
            body["response_format"] = {"type": "json_object", "schema": PROPOSAL_SCHEMA}
        if self.provider is not None:
            body["provider"] = {**self.provider, "allow_fallbacks": False}
        body.update(fam.extra_body(reasoning=reasoning))
        return body

    def manifest(self) -> dict:
        """What a run records about its model (never the key)."""
        f = self.family
        return {
            "base_url": self.base_url,
            "model": self.model,
            "family": f.name,
            "protocol": f.protocol,
            "temperature": f.temperature,
            "top_p": f.top_p,
            "max_tokens": list(f.max_tokens),
            "seed": self.seed,
            "provider": self.provider,
            "json_schema": f.json_schema,
        }

    def complete(self, messages: list[dict], *, reasoning: bool = False) -> Completion:
        """One attempt; raises a named :class:`LLMError` on any failure."""
        body = self.request_body(messages, reasoning=reasoning)
        if self.cassette is not None:
            return self.cassette.play(body, lambda: self._post(body))
        return self._post(body)

    async def acomplete(self, messages: list[dict], *, reasoning: bool = False) -> Completion:
        """The async twin of :meth:`complete` (one ``httpx.AsyncClient`` per call)."""
        body = self.request_body(messages, reasoning=reasoning)
        if self.cassette is not None:
            recorded = self.cassette.lookup(body)
            if recorded is not None:
                return recorded
        url = f"{self.base_url}/chat/completions"
        t0 = time.perf_counter()
        async with httpx.AsyncClient(
            timeout=self.timeout_s, headers=self._headers, transport=self._async_transport
        ) as http:
            try:
                resp = await http.post(url, json=body)
            except httpx.TimeoutException as exc:
                raise LLMTimeoutError(_unreachable(url, exc)) from None
            except httpx.RequestError as exc:
                raise LLMEndpointUnreachableError(_unreachable(url, exc)) from None
        done = _parse_response(resp, time.perf_counter() - t0)
        if self.cassette is not None:
            self.cassette.store(body, done)
        return done

    def _post(self, body: dict) -> Completion:
        url = f"{self.base_url}/chat/completions"
        t0 = time.perf_counter()
        try:
            resp = self._http.post(url, json=body)
        except httpx.TimeoutException as exc:
            raise LLMTimeoutError(_unreachable(url, exc)) from None
        except httpx.RequestError as exc:
            raise LLMEndpointUnreachableError(_unreachable(url, exc)) from None
        return _parse_response(resp, time.perf_counter() - t0)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> ChatClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _unreachable(url: str, exc: httpx.RequestError) -> str:
    return f"LLM endpoint {url} unreachable ({type(exc).__name__}: {exc})"


def _parse_response(resp: httpx.Response, latency: float) -> Completion:
    text = resp.text
    if resp.status_code == 429:
        raise LLMRateLimitError("rate limited", status=429, body=text)
    if resp.status_code >= 400:
        raise LLMServerError("LLM server error", status=resp.status_code, body=text)
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        raise LLMResponseFormatError(f"response body is not JSON: {text[:200]!r}") from None
    return completion_from_json(data, latency)


def completion_from_json(data: dict, latency: float) -> Completion:
    """Validate an OpenAI-style response dict (shared by live calls and replay)."""
    try:
        choice = data["choices"][0]
        message = choice["message"]
    except (KeyError, IndexError, TypeError):
        raise LLMResponseFormatError("response has no choices[0].message") from None
    content = message.get("content")
    finish = choice.get("finish_reason")
    if content is None or not str(content).strip():
        raise LLMResponseFormatError(
            f"choices[0].message.content is {'null' if content is None else 'empty'} "
            f"(finish_reason={finish!r}: the reasoning trace may have used the token budget)"
        )
    usage = data.get("usage")
    if (
        not isinstance(usage, dict)
        or "prompt_tokens" not in usage
        or ("completion_tokens" not in usage)
    ):
        raise MissingUsageError("response has no usage.prompt_tokens/completion_tokens")
    reasoning = message.get("reasoning") or message.get("reasoning_content")
    return Completion(
        content=str(content),
        reasoning=reasoning,
        finish_reason=finish,
        prompt_tokens=int(usage["prompt_tokens"]),
        completion_tokens=int(usage["completion_tokens"]),
        latency_s=latency,
        model=str(data.get("model", "")),
        raw=data,
    )
