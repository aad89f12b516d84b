"""OpenAI Chat Completions over httpx: sync and async, fail-fast, no fallback provider.

By default one attempt. With a :class:`RetryPolicy` (as sweeps use) a 429, a 5xx or a
transport failure (connection refused or reset, a timeout) is retried, honouring the
server's ``Retry-After`` up to a cap, otherwise with bounded jittered exponential backoff
(tenacity); every retry and every second waited is counted. With a limiter
(``supervisors.llm.limits``) each attempt holds one of the endpoint's slots and reports its
outcome to the endpoint's breaker: while the endpoint is down for the sweep, a failed request
waits for it instead of failing its cell.
"""

from __future__ import annotations

import contextlib
import email.utils
import functools
import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any
from urllib.parse import urlparse

import httpx

from columna_gym.validation import is_count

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
from .families import ModelFamily, Sampling, family_for
from .limits import EndpointLimiter, slot

__all__ = [
    "ENV_API_KEY",
    "ENV_BASE_URL",
    "ENV_MODEL",
    "PROPOSAL_SCHEMA",
    "ChatClient",
    "Completion",
    "RetryPolicy",
]

ENV_BASE_URL = "COLUMNA_LLM_BASE_URL"
ENV_MODEL = "COLUMNA_LLM_MODEL"
ENV_API_KEY = "COLUMNA_LLM_API_KEY"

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


def proposal_schema(family: ModelFamily) -> dict:
    """The proposal's JSON schema as a family sends it (with its rationale cap)."""
    if family.rationale_max_chars is None:
        return PROPOSAL_SCHEMA
    props = dict(PROPOSAL_SCHEMA["properties"])
    props["rationale"] = {"type": "string", "maxLength": family.rationale_max_chars}
    return {**PROPOSAL_SCHEMA, "properties": props}


@dataclass(frozen=True, kw_only=True)
class RetryPolicy:
    """How a client retries infrastructure failures (never a malformed reply).

    Attributes:
        max_attempts: attempts in all (the first included); then the error propagates
            (attempts while the endpoint's breaker is open do not count).
        statuses: HTTP statuses worth another attempt.
        transport: retry transport failures (connection refused or reset, timeouts) too.
        retry_after_cap_s: the longest ``Retry-After`` honoured; longer ones wait this long.
        backoff_initial_s, backoff_max_s, jitter_s: exponential backoff without
            ``Retry-After``: initial·2^k capped at max, plus uniform jitter in [0, jitter_s].
    """

    max_attempts: int = 6
    statuses: tuple[int, ...] = (429, 500, 502, 503, 504)
    transport: bool = True
    retry_after_cap_s: float = 60.0
    backoff_initial_s: float = 1.0
    backoff_max_s: float = 30.0
    jitter_s: float = 1.0

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be ≥ 1, got {self.max_attempts}")

    def retryable(self, exc: BaseException) -> bool:
        if isinstance(exc, LLMEndpointUnreachableError):
            return self.transport
        return isinstance(exc, LLMServerError) and exc.status in self.statuses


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


@functools.cache
def _tls():
    """One TLS context per process, as httpx builds it (certifi's bundle, or
    ``$SSL_CERT_FILE`` / ``$SSL_CERT_DIR``): loading the bundle takes ≈ 23 ms of CPU, and a
    sweep builds a client per cell, on threads that share the GIL."""
    return httpx.create_ssl_context(trust_env=True)


class ChatClient:
    """A Chat Completions client for any OpenAI-compatible endpoint.

    Args:
        base_url: e.g. ``http://127.0.0.1:8080/v1``; default ``$COLUMNA_LLM_BASE_URL``.
        model: model id; default ``$COLUMNA_LLM_MODEL``.
        api_key: bearer token; default ``$COLUMNA_LLM_API_KEY``. Never logged or shown.
        require_api_key: raise at construction when no key is set (hosted endpoints).
        family: model family name (default: chosen by model-id prefix).
        timeout_s: httpx's timeout, applied to each phase of a request on its own:
            connecting, waiting for a pooled connection, and each read or write on the
            socket (not the request's total: a reply that keeps trickling in can last longer;
            a sweep's group timeout bounds that).
        seed: passed in the request body (servers may ignore it).
        provider: OpenRouter routing, e.g. ``{"order": ["novita"]}``; ``allow_fallbacks``
            is always sent as false (fail-fast: no other provider).
        transport: an ``httpx`` transport (``MockTransport`` in tests).
        cassette: a :class:`~supervisors.llm.cassette.Cassette` to record or replay.
        retry: a :class:`RetryPolicy` for 429 / 5xx (default: one attempt).
        limiter: the endpoint's shared limiter; each attempt holds one slot.
        replicas: further base URLs of the same model; slot i uses ``urls[i % n]``.
        owner: who holds the limiter's slots (the sweep's group id).
        sampling: a :class:`~supervisors.llm.families.Sampling` overriding the family's pin.

    Counters for the run's records: ``requests`` (attempts sent), ``retries``,
    ``retry_wait_s`` (backoff and Retry-After sleeps), ``queue_wait_s`` (waiting for a slot,
    an open breaker's wait included), ``outage_retries`` (attempts that failed while the
    endpoint was down for the sweep).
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
        retry: RetryPolicy | None = None,
        limiter: EndpointLimiter | None = None,
        replicas: tuple[str, ...] = (),
        owner: str = "",
        sampling: Sampling | None = None,
    ) -> None:
        base_url = base_url or os.environ.get(ENV_BASE_URL)
        model = model or os.environ.get(ENV_MODEL)
        given = {f"base_url / ${ENV_BASE_URL}": base_url, f"model / ${ENV_MODEL}": model}
        if missing := [n for n, v in given.items() if not v]:
            raise MissingBackendConfigError("missing LLM configuration: " + ", ".join(missing))
        key = api_key if api_key is not None else os.environ.get(ENV_API_KEY, "")
        if require_api_key and not key:
            raise MissingAPIKeyError(f"an API key is required: pass api_key= or set ${ENV_API_KEY}")
        self.base_url, self.model, self.seed = base_url.rstrip("/"), model, seed
        self.family: ModelFamily = family_for(model, family)
        if provider is None and "openrouter.ai" in self.base_url:
            provider = {}  # a router: pin what is asked, never fall back to another provider
        self.provider, self.timeout_s, self._key = provider, timeout_s, key
        self.cassette, self.retry, self.limiter, self.owner = cassette, retry, limiter, owner
        self.urls = (self.base_url, *(u.rstrip("/") for u in replicas))
        self.sampling = sampling
        if sampling is not None and sampling.reasoning_budget is not None:
            self.family.reasoning_body(sampling.reasoning_budget)  # no switch: fail now
        self.spec = None  # the EndpointSpec when built by from_spec
        self.requests = self.retries = self.outage_retries = 0
        self.retry_wait_s = self.queue_wait_s = 0.0
        self.prompt_tokens = self.completion_tokens = 0
        self.latency_s = 0.0
        headers = {"Content-Type": "application/json"}
        if key:
            headers["Authorization"] = f"Bearer {key}"
        # a proxy from $HTTP_PROXY cannot reach this machine's loopback (the embedded server)
        self._trust_env = not all(_loopback(u) for u in self.urls)
        self._http = httpx.Client(
            timeout=timeout_s,
            transport=transport,
            headers=headers,
            verify=_tls(),
            trust_env=self._trust_env,
        )
        self._async_transport, self._headers = async_transport, headers

    @classmethod
    def from_spec(cls, spec, **kwargs) -> ChatClient:
        """A client for an :class:`~supervisors.llm.endpoints.EndpointSpec` (its key read
        from the variable the spec names)."""
        client = cls(
            base_url=spec.base_url,
            model=spec.model,
            family=spec.family,
            api_key=spec.api_key(),
            replicas=spec.replicas,
            **kwargs,
        )
        client.spec = spec
        return client

    def __repr__(self) -> str:  # never the key
        return (
            f"ChatClient(base_url={self.base_url!r}, model={self.model!r}, "
            f"family={self.family.name!r}, api_key={'***' if self._key else None})"
        )

    # -- request ---------------------------------------------------------------------------
    def request_body(self, messages: list[dict], *, reasoning: bool) -> dict:
        """The JSON body for ``messages`` (pinned sampling, protocol fields, routing)."""
        fam, smp = self.family, self.sampling
        if smp is not None:  # the setting decides reasoning in every round
            reasoning = smp.reasoning_budget is not None
        msgs = [dict(m) for m in messages]
        prefix = fam.system_prefix(reasoning=reasoning)
        if prefix and msgs and msgs[0]["role"] == "system":
            msgs[0]["content"] = prefix + msgs[0]["content"]
        body: dict[str, Any] = {
            "model": self.model,
            "messages": msgs,
            "temperature": fam.temperature if smp is None else smp.temperature,
            "top_p": fam.top_p if smp is None else smp.top_p,
            "max_tokens": fam.max_tokens[1 if reasoning else 0],
        }
        if self.seed is not None:
            body["seed"] = self.seed
        if fam.json_schema:
            body["response_format"] = {"type": "json_object", "schema": proposal_schema(fam)}
        if self.provider is not None:
            body["provider"] = {**self.provider, "allow_fallbacks": False}
        if smp is not None and smp.reasoning_budget is not None:
            body.update(fam.reasoning_body(smp.reasoning_budget))
        else:
            body.update(fam.extra_body(reasoning=reasoning))
        return body

    def manifest(self) -> dict:
        """What a run records about its model (never the key)."""
        f, smp = self.family, self.sampling
        return {
            "base_url": self.base_url,
            "model": self.model,
            "family": f.name,
            "protocol": f.protocol,
            "temperature": f.temperature if smp is None else smp.temperature,
            "top_p": f.top_p if smp is None else smp.top_p,
            "sampling": None if smp is None else smp.label,
            "max_tokens": list(f.max_tokens),
            "seed": self.seed,
            "provider": self.provider,
            "json_schema": f.json_schema,
            "rationale_max_chars": f.rationale_max_chars,
        }

    def complete(self, messages: list[dict], *, reasoning: bool = False) -> Completion:
        """One attempt; raises a named :class:`LLMError` on any failure."""
        body = self.request_body(messages, reasoning=reasoning)
        with self._billed():
            if self.cassette is not None:
                done = self.cassette.play(body, lambda: self._post(body))
            else:
                done = self._post(body)
        return self._counted(done)

    @contextlib.contextmanager
    def _billed(self) -> Iterator[None]:
        """A reply that failed for its content still counts the tokens it was billed."""
        try:
            yield
        except LLMResponseFormatError as exc:
            self.prompt_tokens += exc.prompt_tokens
            self.completion_tokens += exc.completion_tokens
            raise

    def _counted(self, done: Completion) -> Completion:
        """``done`` added to the client's token and latency counters (every path's)."""
        self.prompt_tokens += done.prompt_tokens
        self.completion_tokens += done.completion_tokens
        self.latency_s += done.latency_s
        return done

    async def acomplete(self, messages: list[dict], *, reasoning: bool = False) -> Completion:
        """The async twin of :meth:`complete` (one ``httpx.AsyncClient`` per call; one
        attempt, no limiter: sweeps use the sync path)."""
        body = self.request_body(messages, reasoning=reasoning)
        cas = self.cassette
        with self._billed():
            done = None if cas is None else cas.lookup(body)
            if done is None:
                with contextlib.nullcontext() if cas is None else cas.failures_recorded(body):
                    done = await self._apost(body)
                if cas is not None:
                    done = cas.store(body, done)  # with its request hash
        return self._counted(done)

    async def _apost(self, body: dict) -> Completion:
        url = f"{self.base_url}/chat/completions"
        t0 = time.perf_counter()
        async with httpx.AsyncClient(
            timeout=self.timeout_s,
            headers=self._headers,
            transport=self._async_transport,
            verify=_tls(),
            trust_env=self._trust_env,
        ) as http:
            with _transport_errors(url):
                resp = await http.post(url, json=body)
        return _parse_response(resp, time.perf_counter() - t0)

    def _post(self, body: dict) -> Completion:
        """The live call: one attempt, or the retry policy's attempts; while the endpoint's
        breaker is open (an outage of the sweep), the attempts start anew once it is back."""
        while True:
            try:
                return self._attempts(body)
            except (LLMEndpointUnreachableError, LLMServerError) as exc:
                if not self._in_outage(exc):
                    raise
                self.outage_retries += 1

    def _in_outage(self, exc: BaseException) -> bool:
        lim = self.limiter
        if self.retry is None or not self.retry.retryable(exc) or lim is None:
            return False
        return hasattr(lim, "outage_since") and lim.outage_since() is not None

    def _attempts(self, body: dict) -> Completion:
        pol = self.retry
        if pol is None:
            return self._attempt(body)
        import tenacity

        # the cap bounds the exponential, not the jitter: capped waits stay spread out
        backoff = tenacity.wait_exponential(
            multiplier=pol.backoff_initial_s, max=pol.backoff_max_s
        ) + tenacity.wait_random(0, pol.jitter_s)

        def wait(state: tenacity.RetryCallState) -> float:
            ra = getattr(state.outcome.exception(), "retry_after_s", None)
            return min(ra, pol.retry_after_cap_s) if ra is not None else backoff(state)

        def sleep(seconds: float) -> None:  # counted as slept, not as planned
            self.retries += 1
            t0 = time.perf_counter()
            time.sleep(seconds)
            self.retry_wait_s += time.perf_counter() - t0

        retrying = tenacity.Retrying(
            stop=tenacity.stop_after_attempt(pol.max_attempts),
            wait=wait,
            retry=tenacity.retry_if_exception(pol.retryable),
            sleep=sleep,
            reraise=True,
        )
        try:
            return retrying(self._attempt, body)
        except LLMServerError as exc:
            exc.attempts = retrying.statistics.get("attempt_number", 1)
            raise

    def _attempt(self, body: dict) -> Completion:
        with slot(self.limiter, self.owner) as (i, waited):
            self.queue_wait_s += waited
            url = f"{self.urls[i % len(self.urls)]}/chat/completions"
            self.requests += 1
            t0 = time.perf_counter()
            # the group id lets a server's own accounting attribute requests to cells
            headers = {"X-Columna-Group": self.owner} if self.owner else None
            try:
                with _transport_errors(url):
                    resp = self._http.post(url, json=body, headers=headers)
            except LLMEndpointUnreachableError:
                self._report(False, reached=False)
                raise
            self._report(not self._down_status(resp.status_code), reached=True)
            return _parse_response(resp, time.perf_counter() - t0)

    def _down_status(self, status: int) -> bool:
        """A status that says the endpoint is down: a 5xx the policy retries (a 501 is an
        answer that fails its cell, not an outage to wait out)."""
        retried = self.retry.statuses if self.retry is not None else (500, 502, 503, 504)
        return status >= 500 and status in retried

    def _report(self, answered: bool, *, reached: bool) -> None:
        if self.limiter is not None and hasattr(self.limiter, "report"):
            self.limiter.report(answered, reached=reached)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> ChatClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _loopback(url: str) -> bool:
    """A URL of this machine's loopback interface (no proxy can reach it)."""
    return urlparse(url).hostname in ("127.0.0.1", "localhost", "::1")


@contextlib.contextmanager
def _transport_errors(url: str) -> Iterator[None]:
    """httpx's transport failures as named errors that name the URL."""
    try:
        yield
    except httpx.RequestError as exc:
        timeout = isinstance(exc, httpx.TimeoutException)
        kind = LLMTimeoutError if timeout else LLMEndpointUnreachableError
        raise kind(f"LLM endpoint {url} unreachable ({type(exc).__name__}: {exc})") from None


def _parse_response(resp: httpx.Response, latency: float) -> Completion:
    text = resp.text
    after = retry_after_s(resp.headers.get("retry-after"))
    if resp.status_code == 429:
        raise LLMRateLimitError("rate limited", status=429, body=text, retry_after_s=after)
    if resp.status_code >= 400:
        raise LLMServerError(
            "LLM server error", status=resp.status_code, body=text, retry_after_s=after
        )
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        raise LLMResponseFormatError(f"response body is not JSON: {text[:200]!r}") from None
    return completion_from_json(data, latency)


def retry_after_s(value: str | None, *, now: datetime | None = None) -> float | None:
    """``Retry-After`` as seconds (delta-seconds or an HTTP date, counted from ``now``,
    default the clock's); ``None`` if unreadable."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - (now or datetime.now(UTC))).total_seconds())


def completion_from_json(data: dict, latency: float) -> Completion:
    """Validate an OpenAI-style response dict (shared by live calls and replay). A reply
    that fails for its content keeps its valid usage on the error (it was billed)."""
    try:
        tokens, no_usage = _token_counts(data), None
    except MissingUsageError as exc:
        tokens, no_usage = None, exc
    try:
        choice, message, content = _choice(data)
    except LLMResponseFormatError as exc:
        if tokens is not None:
            exc.prompt_tokens, exc.completion_tokens = tokens
        raise
    if no_usage is not None:
        raise no_usage
    reasoning = message.get("reasoning") or message.get("reasoning_content")
    return Completion(
        content=content,
        reasoning=reasoning,
        finish_reason=choice.get("finish_reason"),
        prompt_tokens=tokens[0],
        completion_tokens=tokens[1],
        latency_s=latency,
        model=str(data.get("model", "")),
        raw=data,
    )


def _choice(data) -> tuple[dict, dict, str]:
    """``choices[0]``, its message and its non-empty content."""
    try:
        choice = data["choices"][0]
        message = choice["message"]
    except (KeyError, IndexError, TypeError):
        raise LLMResponseFormatError("response has no choices[0].message") from None
    if not isinstance(message, dict):
        raise LLMResponseFormatError(f"choices[0].message is not an object: {message!r:.80}")
    content = message.get("content")
    if content is None or not str(content).strip():
        raise LLMResponseFormatError(
            f"choices[0].message.content is {'null' if content is None else 'empty'} "
            f"(finish_reason={choice.get('finish_reason')!r}: the reasoning trace may have "
            "used the token budget)"
        )
    return choice, message, str(content)


def _token_counts(data) -> tuple[int, int]:
    """``usage``'s prompt and completion tokens: non-negative whole numbers (``12.0`` from a
    server that writes floats is 12; a bool, a fraction, a string or a negative count is no
    count a bill can be made of)."""
    usage = data.get("usage") if isinstance(data, dict) else None
    if not isinstance(usage, dict) or not {"prompt_tokens", "completion_tokens"} <= usage.keys():
        raise MissingUsageError("response has no usage.prompt_tokens/completion_tokens")
    tokens = tuple(usage[k] for k in ("prompt_tokens", "completion_tokens"))
    whole = [is_count(t) or (isinstance(t, float) and t.is_integer()) for t in tokens]
    if not (all(whole) and all(t >= 0 for t in tokens)):
        raise MissingUsageError(
            f"usage's token counts are not non-negative integers: {usage!r:.120}"
        )
    return int(tokens[0]), int(tokens[1])
