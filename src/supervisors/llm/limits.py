"""One limiter per endpoint, shared by every worker of a sweep.

A limiter hands out *slots* (at most ``max_concurrency`` requests in flight) and, when a rate
is set, spaces requests to ``requests_per_min``. The slot index also picks the replica a
request goes to (the embedded server runs one process per slot).

* :class:`FileLimiter` — the processes and threads of one machine (the local pool, a Ray
  cluster on one host, ``run_cell``). A slot is an exclusive ``flock`` on one of N files, so
  the kernel gives it back when a worker that held it is killed (a group timeout); the rate
  is a pyrate-limiter SQLite bucket with a file lock, shared the same way.
* :class:`RayLimiter` — a Ray actor, for clusters of several machines; a slot is leased to
  an owner (the group), and a group killed on timeout has its leases returned by the driver.

Both are picklable handles; each process builds what it needs on first use.

Both also carry the endpoint's **circuit breaker** (:class:`Breaker`, one definition under
both): every attempt reports whether the endpoint answered; after a run of consecutive
transport failures or 5xx answers across the sweep the breaker opens, no request is sent but
one probe at a time (with backoff), and ``acquire`` waits until a probe has an answer. An
outage longer than :attr:`OutagePolicy.max_outage_s`, or an endpoint that never answered,
raises :class:`~supervisors.llm.errors.EndpointOutageError` to whoever waits.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from columna_gym.files import atomic_write

from .errors import EndpointOutageError

__all__ = [
    "Breaker",
    "EndpointLimiter",
    "FileLimiter",
    "OutagePolicy",
    "RayLimiter",
    "slot",
]

_POLL_S = 0.005
_BREAKER_POLL_S = 0.25  # how often a request waiting on an open breaker looks again


@runtime_checkable
class EndpointLimiter(Protocol):
    """What a client needs: take a slot (waiting as long as it takes), give it back."""

    max_concurrency: int

    def acquire(self, owner: str = "") -> int: ...

    def release(self, slot: int) -> None: ...

    def report(self, answered: bool, *, reached: bool = True) -> None: ...

    def outage_since(self) -> float | None: ...


@contextlib.contextmanager
def slot(limiter: EndpointLimiter | None, owner: str = "") -> Iterator[tuple[int, float]]:
    """``with slot(lim) as (index, waited_s):`` — index 0 and no wait without a limiter."""
    if limiter is None:
        yield 0, 0.0
        return
    t0 = time.perf_counter()
    i = limiter.acquire(owner)
    try:
        yield i, time.perf_counter() - t0
    finally:
        limiter.release(i)


@dataclass(frozen=True, kw_only=True)
class OutagePolicy:
    """When an endpoint counts as down, how it is probed, and how long a sweep waits for it.

    Attributes:
        failures_to_open: consecutive transport failures or 5xx answers, across every worker
            of the sweep, that open the breaker.
        probe_initial_s, probe_max_s: the wait before the first probe, doubled after each
            failed probe up to the max.
        probe_timeout_s: a probe that reports nothing by then (its worker was killed) lets
            another go.
        max_outage_s: the longest outage a sweep waits through; then ``EndpointOutageError``.
    """

    failures_to_open: int = 5
    probe_initial_s: float = 1.0
    probe_max_s: float = 30.0
    probe_timeout_s: float = 300.0
    max_outage_s: float = 900.0

    def __post_init__(self) -> None:
        if self.failures_to_open < 1 or self.max_outage_s <= 0 or self.probe_initial_s <= 0:
            raise ValueError(
                "OutagePolicy needs failures_to_open ≥ 1, probe_initial_s > 0 and "
                f"max_outage_s > 0, got {self}"
            )


@dataclass(kw_only=True)
class Breaker:
    """An endpoint's health as the sweep has seen it (times are ``time.time()`` seconds, so
    that every process of one machine reads them alike).

    Closed, every request goes; open (``open_since`` set), only a probe at a time, at
    ``next_probe``; the first answer closes it and the outage is kept in ``outages``.
    """

    consecutive: int = 0
    open_since: float | None = None
    next_probe: float = 0.0
    probe_s: float = 0.0
    probing_until: float = 0.0
    answered: int = 0  # attempts the endpoint answered (any status below 500)
    failed: int = 0  # transport failures and 5xx answers
    responses: int = 0  # attempts that got any HTTP answer back (5xx included)
    outages: list = field(default_factory=list)  # [start, end] of each outage

    def report(
        self, answered: bool, now: float, policy: OutagePolicy, *, reached: bool = True
    ) -> None:
        """One attempt's outcome: ``answered`` (the endpoint is up), ``reached`` (any HTTP
        answer came back, a 5xx included)."""
        self.responses += int(reached)
        if answered:
            self.answered += 1
            self.consecutive = 0
            self.probing_until = 0.0
            if self.open_since is not None:
                self.outages.append([self.open_since, now])
                self.open_since = None
            return
        self.failed += 1
        self.consecutive += 1
        if self.open_since is None:
            if self.consecutive < policy.failures_to_open:
                return
            self.open_since, self.probe_s = now, policy.probe_initial_s
        elif self.probing_until:  # the probe failed: back off (not for requests sent before)
            self.probe_s = min(2 * self.probe_s, policy.probe_max_s)
        else:
            return
        self.probing_until = 0.0
        self.next_probe = now + self.probe_s

    def admit(self, now: float, policy: OutagePolicy, name: str) -> bool:
        """May a request go now? Open past the next probe time, it goes as the probe."""
        if self.open_since is None:
            return True
        self.check(now, policy, name)
        if now >= self.next_probe and now >= self.probing_until:
            self.probing_until = now + policy.probe_timeout_s
            return True
        return False

    def check(self, now: float, policy: OutagePolicy, name: str) -> None:
        """Raise ``EndpointOutageError`` for an outage past the maximum, or an endpoint that
        is down and never sent any HTTP answer in this sweep (a wrong URL is not an outage to
        wait out; a server answering 503 while it loads is up)."""
        if self.open_since is None:
            return
        where = f"LLM endpoint {name or '(unnamed)'}"
        if self.responses == 0:
            raise EndpointOutageError(
                f"{where} never answered: {self.failed} attempts in a row failed (connection "
                "refused or timeout); check its URL and that it is up"
            )
        if now - self.open_since > policy.max_outage_s:
            since = time.strftime("%H:%M:%S", time.localtime(self.open_since))
            raise EndpointOutageError(
                f"{where} unreachable since {since}, longer than the maximum outage of "
                f"{policy.max_outage_s:g} s; rerun the same command to resume once it is back"
            )

    def view(self) -> dict:
        return asdict(self)


class FileLimiter:
    """Slots as ``flock``-ed files under ``root``, a rate as a pyrate-limiter SQLite bucket,
    the breaker as a JSON file changed under a lock.

    Args:
        max_concurrency: requests in flight, across every process using this handle.
        requests_per_min: optional request rate.
        root: a directory for the lock files (default: a new temporary directory).
        name: the endpoint's name, in messages.
        outage: the breaker's :class:`OutagePolicy`.
    """

    def __init__(
        self,
        *,
        max_concurrency: int,
        requests_per_min: float | None = None,
        root: str | Path | None = None,
        name: str = "",
        outage: OutagePolicy | None = None,
    ) -> None:
        if max_concurrency < 1:
            raise ValueError(f"max_concurrency must be ≥ 1, got {max_concurrency}")
        self.max_concurrency = int(max_concurrency)
        self.requests_per_min = requests_per_min
        self.name, self.outage = name, outage or OutagePolicy()
        self.root = Path(tempfile.mkdtemp(prefix="columna-lim-") if root is None else root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._fds: dict[int, int] = {}
        self._rate = None

    _HANDLE = ("max_concurrency", "requests_per_min", "root", "name", "outage")

    def __getstate__(self) -> dict:  # the handle, not this process's locks
        return {k: self.__dict__[k] for k in self._HANDLE}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _fds={}, _rate=None)

    def acquire(self, owner: str = "") -> int:
        self._wait_admitted()
        i = self._wait_slot()
        try:
            # the rate's token after the slot (as the Ray actor takes them): a token taken
            # while queued would let the queue out in a burst when slots free
            self._wait_rate()
        except BaseException:
            self.release(i)
            raise
        return i

    def _wait_slot(self) -> int:
        while True:
            for i in range(self.max_concurrency):
                if i in self._fds:  # this handle holds it already (another thread)
                    continue
                fd = os.open(self.root / f"slot{i}.lock", os.O_RDWR | os.O_CREAT, 0o600)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    continue
                if i in self._fds:  # raced with a thread of this process
                    os.close(fd)
                    continue
                self._fds[i] = fd
                return i
            time.sleep(_POLL_S)

    def release(self, slot: int) -> None:
        fd = self._fds.pop(slot, None)
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def report(self, answered: bool, *, reached: bool = True) -> None:
        """One attempt's outcome: ``answered`` unless a transport failure or a 5xx;
        ``reached`` unless a transport failure."""
        with self._breaker() as b:
            b.report(answered, time.time(), self.outage, reached=reached)

    def outage_since(self) -> float | None:
        with self._breaker() as b:
            return b.open_since

    def health(self, *, check: bool = True) -> dict:
        """The breaker's state and the requests in flight now (for a progress line);
        ``check``: raise ``EndpointOutageError`` past the maximum outage."""
        with self._breaker() as b:
            if check:
                b.check(time.time(), self.outage, self.name)
            return {**b.view(), "in_flight": self._held(), "max_outage_s": self.outage.max_outage_s}

    def _held(self) -> int:
        n = 0
        for i in range(self.max_concurrency):
            path = self.root / f"slot{i}.lock"
            if not path.exists():
                continue
            fd = os.open(path, os.O_RDONLY)
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_UN)
            except BlockingIOError:
                n += 1
            finally:
                os.close(fd)
        return n

    def _wait_admitted(self) -> None:
        while True:
            with self._breaker() as b:
                if b.admit(time.time(), self.outage, self.name):
                    return
            time.sleep(_BREAKER_POLL_S)

    @contextlib.contextmanager
    def _breaker(self) -> Iterator[Breaker]:
        """The breaker, read and (when changed) written back under the root's lock."""
        fd = os.open(self.root / "breaker.lock", os.O_RDWR | os.O_CREAT, 0o600)
        path = self.root / "breaker.json"
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            before = path.read_text() if path.exists() else ""
            b = Breaker(**json.loads(before)) if before else Breaker()
            yield b
            after = json.dumps(b.view())
            if after != before:
                atomic_write(path, after)
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def _wait_rate(self) -> None:
        if self.requests_per_min is None:
            return
        if self._rate is None:
            from pyrate_limiter import Limiter
            from pyrate_limiter.buckets import SQLiteBucket

            bucket = SQLiteBucket.init_from_file(
                [_rate(self.requests_per_min)],
                table="columna_rate",
                db_path=str(self.root / "rate.sqlite"),
                create_new_table=True,
                use_file_lock=True,
            )
            self._rate = Limiter(bucket)
        self._rate.try_acquire("requests", blocking=True)


class RayLimiter:
    """A limiter actor on a Ray cluster (created by the driver, used by every task).

    ``release_owner(owner)`` returns the slots of a task that was killed while holding them.
    """

    def __init__(
        self,
        *,
        max_concurrency: int,
        requests_per_min: float | None = None,
        name: str = "",
        outage: OutagePolicy | None = None,
    ) -> None:
        import ray

        self.max_concurrency = int(max_concurrency)
        self.requests_per_min = requests_per_min
        self.name, self.outage = name, outage or OutagePolicy()
        actor = _limiter_actor(ray)
        self._actor = actor.remote(self.max_concurrency, requests_per_min, name, self.outage)

    def acquire(self, owner: str = "") -> int:
        return _ray_get(self._actor.acquire.remote(owner))

    def release(self, slot: int) -> None:
        self._actor.release.remote(slot)

    def release_owner(self, owner: str) -> None:
        _ray_get(self._actor.release_owner.remote(owner))

    def report(self, answered: bool, *, reached: bool = True) -> None:
        _ray_get(self._actor.report.remote(answered, reached))

    def outage_since(self) -> float | None:
        return _ray_get(self._actor.health.remote())["open_since"]

    def health(self, *, check: bool = True) -> dict:
        h = _ray_get(self._actor.health.remote())
        if check:
            b = Breaker(**{k: h[k] for k in Breaker().view()})
            b.check(time.time(), self.outage, self.name)
        return {**h, "max_outage_s": self.outage.max_outage_s}

    def peak(self) -> int:
        """The most slots ever held at once (a test's view of the limiter)."""
        return _ray_get(self._actor.peak.remote())


def _ray_get(ref):
    import ray

    return ray.get(ref)


def _rate(requests_per_min: float):
    """The rate as whole requests per window: 1 request per 60/rpm s (no bursts)."""
    from pyrate_limiter import Rate

    return Rate(1, max(1, round(60_000 / requests_per_min)))


def _limiter_actor(ray):
    @ray.remote(num_cpus=0, max_concurrency=1000)
    class _Actor:
        def __init__(self, n: int, rpm: float | None, name: str, outage: OutagePolicy) -> None:
            import asyncio

            self.free = asyncio.Queue()
            for i in range(n):
                self.free.put_nowait(i)
            self.held: dict[int, str] = {}
            self.most = 0
            self.rate = None
            self.name, self.outage, self.breaker = name, outage, Breaker()
            if rpm:
                from pyrate_limiter import Limiter

                self.rate = Limiter(_rate(rpm))

        async def acquire(self, owner: str) -> int:
            import asyncio

            while not self.breaker.admit(time.time(), self.outage, self.name):
                await asyncio.sleep(_BREAKER_POLL_S)
            i = await self.free.get()
            if self.rate is not None:
                await self.rate.try_acquire_async("requests", blocking=True)
            self.held[i] = owner
            self.most = max(self.most, len(self.held))
            return i

        async def release(self, i: int) -> None:
            if self.held.pop(i, None) is not None:
                self.free.put_nowait(i)

        async def release_owner(self, owner: str) -> None:
            for i, o in list(self.held.items()):
                if o == owner:
                    await self.release(i)

        async def report(self, answered: bool, reached: bool) -> None:
            self.breaker.report(answered, time.time(), self.outage, reached=reached)

        async def health(self) -> dict:
            return {**self.breaker.view(), "in_flight": len(self.held)}

        async def peak(self) -> int:
            return self.most

    return _Actor
