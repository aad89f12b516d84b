"""The LLM side of a sweep: which endpoint each LLM cell talks to, the limiter shared by
every worker, retries, and record / replay of every transcript.

One :class:`LLMRuntime` is built by the driver and sent to every worker (it pickles: specs
are data, limiters are handles, the key stays in the environment).
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from supervisors.llm.client import RetryPolicy
from supervisors.llm.endpoints import EndpointSpec
from supervisors.llm.errors import (
    CassetteMissError,
    EndpointConfigError,
    RecordingMismatchError,
)
from supervisors.llm.limits import OutagePolicy

__all__ = ["ENDPOINTS_FILE", "LLMRuntime", "llm_runtime"]

#: the endpoints a recorded sweep used (no keys), beside its cassettes
ENDPOINTS_FILE = "endpoints.json"
_CASSETTES: dict = {}  # (directory, group id) -> Cassette, per process


@dataclass(frozen=True, kw_only=True)
class LLMRuntime:
    """What a worker needs to build an LLM cell's client.

    Attributes:
        endpoints: by name. ``default``: the endpoint of configs without ``@name``.
        limiters: one per endpoint name (``None`` in replay: no request is made).
        retry: the retry policy for 429 / 5xx.
        record_dir: write ``<group id>.jsonl`` per group; ``replay_dir``: read them, no calls.
        restarts: the embedded server's slot restarts, as the driver's supervisor logs them
            (slot, exit code, time); the driver's copy is the one that fills.
    """

    endpoints: dict[str, EndpointSpec]
    default: str | None = None
    limiters: dict = field(default_factory=dict)
    retry: RetryPolicy = field(default_factory=RetryPolicy)
    record_dir: str | None = None
    replay_dir: str | None = None
    restarts: list = field(default_factory=list, compare=False)

    def spec_for(self, endpoint_name: str | None) -> EndpointSpec:
        name = endpoint_name or self.default
        if name is None or name not in self.endpoints:
            raise EndpointConfigError(
                f"no LLM endpoint {name!r} in this sweep; have: {', '.join(self.endpoints)}"
            )
        return self.endpoints[name]

    def client(self, endpoint_name: str | None, *, owner: str, sampling=None):
        """A fresh client for one cell; the group's cassette when recording or replaying."""
        from supervisors.llm import ChatClient

        spec = self.spec_for(endpoint_name)
        return ChatClient.from_spec(
            spec,
            cassette=self.cassette(owner),
            retry=self.retry,
            limiter=self.limiters.get(spec.name),
            owner=owner,
            sampling=sampling or spec.sampling(),
        )

    def cassette(self, owner: str):
        """One cassette per group and process: its arms share it in the order they ran, so
        identical requests replay in order. Recording starts the group's file anew."""
        from supervisors.llm import Cassette

        root = self.replay_dir or self.record_dir
        if root is None:
            return None
        key = (root, owner)
        if key not in _CASSETTES:
            path = Path(root) / f"{owner}.jsonl"
            if self.replay_dir is not None:
                if not path.exists():
                    raise CassetteMissError(f"no transcript {path} to replay (no live call)")
                _CASSETTES[key] = Cassette(path, mode="replay")
            else:
                _CASSETTES[key] = Cassette(path, mode="record", fresh=True)
        return _CASSETTES[key]

    def start_group(self, owner: str) -> None:
        """A group (re)starts: its cassette is opened anew on first use."""
        self.end_group(owner)

    def end_group(self, owner: str) -> None:
        """A group is over: its cassette goes (a worker runs many groups in turn, and a
        replayed group's tape is held whole)."""
        root = self.replay_dir or self.record_dir
        _CASSETTES.pop((root, owner), None)

    def manifest(self) -> list[dict]:
        return [s.manifest() for s in self.endpoints.values()]

    def identity(self) -> dict[str, list]:
        """What decides an LLM cell's results, per endpoint name: the model, its request
        family and a pinned sampling (not its host, limits or prices): a sweep resumed on
        another model is another sweep."""
        return _identity(self.endpoints.values())


def _identity(specs) -> dict[str, list]:
    """Per endpoint name, what decides its cells' results (see :meth:`LLMRuntime.identity`)."""
    keys = ("model", "family", "temperature", "top_p", "reasoning_budget")
    return {s.name: [getattr(s, k) for k in keys] for s in specs}


def check_sampling(groups, specs: list[EndpointSpec] | None) -> None:
    """Before any cell runs: a reasoning-on sampling setting needs a family with a
    reasoning switch on every endpoint it runs on (``specs`` ``None``: the embedded model)."""
    from supervisors.llm.families import family_for
    from supervisors.llm.local import LOCAL_MODEL

    from .configs import get_config

    by_name = {s.name: s for s in specs} if specs else {}
    default = specs[0] if specs else EndpointSpec(name="smollm2", base_url="", model=LOCAL_MODEL)
    for g in groups:
        cfg = get_config(g.config)
        if cfg.sampling is None or cfg.sampling.reasoning_budget is None:
            continue
        spec = by_name.get(cfg.endpoint, default)
        fam = family_for(spec.model, spec.family)
        if not fam.has_reasoning_switch:
            from supervisors.llm.errors import ReasoningNotSupportedError

            raise ReasoningNotSupportedError(
                f"{g.config}: the {fam.name!r} family of endpoint {spec.name!r} has no "
                "reasoning switch; run the DoE with R=off only (e.g. doe:R=off)"
            )


def needs_llm(configs: list[str]) -> bool:
    from .configs import get_config

    return any(get_config(c).uses_llm for c in configs)


def expand_configs(configs: list[str], names: list[str]) -> list[str]:
    """With several endpoints each LLM config runs once per endpoint, as ``config@name``."""
    from .configs import get_config

    if len(names) <= 1:
        return list(configs)
    out = []
    for c in configs:
        cfg = get_config(c)
        if cfg.uses_llm and cfg.endpoint is None:
            out.extend(replace(cfg.key, endpoint=n).format() for n in names)
        else:
            out.append(c)
    return out


@contextlib.contextmanager
def llm_runtime(
    configs: list[str],
    *,
    endpoints: list[EndpointSpec] | None,
    ray_limiter: bool = False,
    record: str | Path | None = None,
    replay: str | Path | None = None,
    embedded_slots: int | None = None,
    retry: RetryPolicy | None = None,
    outage: OutagePolicy | None = None,
) -> Iterator[LLMRuntime | None]:
    """The sweep's runtime, with the embedded server running when no endpoint is given
    (``None`` when no config needs an LLM). ``ray_limiter``: each endpoint's limiter is an
    actor on the Ray cluster (one that spans machines); otherwise a file limiter on this
    machine."""
    if not needs_llm(configs):
        yield None
        return
    if record is not None and replay is not None:
        raise EndpointConfigError("--record and --replay exclude each other")
    retry = retry or RetryPolicy()
    if replay is not None:
        specs = recorded_endpoints(Path(replay))
        yield LLMRuntime(
            endpoints={s.name: s for s in specs},
            default=specs[0].name,
            retry=retry,
            replay_dir=str(replay),
        )
        return
    with contextlib.ExitStack() as stack:
        restarts: list = []
        if endpoints is None:
            endpoints = [stack.enter_context(_embedded(embedded_slots, restarts))]
        names = [s.name for s in endpoints]
        if len(set(names)) != len(names):
            raise EndpointConfigError(f"endpoint names must differ, got {names}")
        if record is not None:
            _check_recording(Path(record), endpoints)
            Path(record).mkdir(parents=True, exist_ok=True)
            _write_endpoints(Path(record), endpoints)
        # the file limiters' lock files live as long as the sweep, then go
        locks = None
        if not ray_limiter:
            locks = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="columna-lim-")))
        yield LLMRuntime(
            endpoints={s.name: s for s in endpoints},
            default=endpoints[0].name,
            limiters={
                s.name: _limiter(s, outage, None if locks is None else locks / str(i))
                for i, s in enumerate(endpoints)
            },
            retry=retry,
            record_dir=None if record is None else str(record),
            restarts=restarts,
        )


@contextlib.contextmanager
def _embedded(slots: int | None, restarts: list) -> Iterator[EndpointSpec]:
    """The embedded server, supervised: a slot whose process dies is restarted (its
    restarts appended to ``restarts``), and the requests it was serving are retried."""
    from supervisors.llm.local import local_server

    with local_server(slots=slots or 1, supervise=True, restarts=restarts) as ep:
        yield EndpointSpec(
            name="smollm2",
            base_url=ep.base_url,
            model=ep.model,
            replicas=ep.replicas,
            max_concurrency=ep.slots,
            embedded=True,
        )


def _limiter(spec: EndpointSpec, outage: OutagePolicy | None, locks: Path | None):
    """A limiter actor on a cluster of several machines (``locks`` None); the file limiter
    with its lock files under ``locks`` where every worker runs on this one (the local pool,
    a Ray cluster started here): no actor to start, no round trip per request."""
    from supervisors.llm.limits import FileLimiter, RayLimiter

    kw = dict(
        max_concurrency=spec.max_concurrency,
        requests_per_min=spec.requests_per_min,
        name=spec.name,
        outage=outage,
    )
    return RayLimiter(**kw) if locks is None else FileLimiter(root=locks, **kw)


def _write_endpoints(root: Path, specs: list[EndpointSpec]) -> None:
    from .store import atomic_write

    body = json.dumps([s.manifest() for s in specs], indent=1).encode()
    atomic_write(root / ENDPOINTS_FILE, body)


def _check_recording(root: Path, specs: list[EndpointSpec]) -> None:
    """Before ``endpoints.json`` is written: a directory holding another identity's tapes
    is refused (overwritten, it would describe tapes of a model they are not from)."""
    if not (root / ENDPOINTS_FILE).exists():
        return
    old, new = _identity(recorded_endpoints(root)), _identity(specs)
    if old != new:
        raise RecordingMismatchError(
            f"{root} holds the transcripts of other endpoints (model, family, sampling: "
            f"{old}; this sweep's: {new}); record into another directory (nothing was "
            "overwritten)"
        )


def recorded_endpoints(root: str | Path) -> list[EndpointSpec]:
    """The endpoints a recorded sweep used (``endpoints.json`` beside its transcripts)."""
    root = Path(root)
    path = root / ENDPOINTS_FILE
    if not path.exists():
        raise CassetteMissError(f"{root} holds no recorded sweep ({ENDPOINTS_FILE} missing)")
    try:
        return [EndpointSpec.from_manifest(d) for d in json.loads(path.read_text())]
    except (ValueError, TypeError) as exc:  # not JSON, or not a list of specs
        raise EndpointConfigError(f"{path} is not a list of endpoints: {exc}") from None
