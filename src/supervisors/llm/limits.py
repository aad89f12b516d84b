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
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

__all__ = ["EndpointLimiter", "FileLimiter", "RayLimiter", "slot"]

_POLL_S = 0.005


@runtime_checkable
class EndpointLimiter(Protocol):
    """What a client needs: take a slot (waiting as long as it takes), give it back."""

    max_concurrency: int

    def acquire(self, owner: str = "") -> int: ...

    def release(self, slot: int) -> None: ...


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


class FileLimiter:
    """Slots as ``flock``-ed files under ``root``, a rate as a pyrate-limiter SQLite bucket.

    Args:
        max_concurrency: requests in flight, across every process using this handle.
        requests_per_min: optional request rate.
        root: a directory for the lock files (default: a new temporary directory).
    """

    def __init__(
        self,
        *,
        max_concurrency: int,
        requests_per_min: float | None = None,
        root: str | Path | None = None,
    ) -> None:
        if max_concurrency < 1:
            raise ValueError(f"max_concurrency must be ≥ 1, got {max_concurrency}")
        self.max_concurrency = int(max_concurrency)
        self.requests_per_min = requests_per_min
        self.root = Path(tempfile.mkdtemp(prefix="columna-lim-") if root is None else root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._fds: dict[int, int] = {}
        self._rate = None

    def __getstate__(self) -> dict:  # the handle, not this process's locks
        return {k: self.__dict__[k] for k in ("max_concurrency", "requests_per_min", "root")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _fds={}, _rate=None)

    def acquire(self, owner: str = "") -> int:
        self._wait_rate()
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

    def __init__(self, *, max_concurrency: int, requests_per_min: float | None = None) -> None:
        import ray

        self.max_concurrency = int(max_concurrency)
        self.requests_per_min = requests_per_min
        self._actor = _limiter_actor(ray).remote(self.max_concurrency, requests_per_min)

    def acquire(self, owner: str = "") -> int:
        return _ray_get(self._actor.acquire.remote(owner))

    def release(self, slot: int) -> None:
        self._actor.release.remote(slot)

    def release_owner(self, owner: str) -> None:
        _ray_get(self._actor.release_owner.remote(owner))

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
        def __init__(self, n: int, rpm: float | None) -> None:
            import asyncio

            self.free = asyncio.Queue()
            for i in range(n):
                self.free.put_nowait(i)
            self.held: dict[int, str] = {}
            self.most = 0
            self.rate = None
            if rpm:
                from pyrate_limiter import Limiter

                self.rate = Limiter(_rate(rpm))

        async def acquire(self, owner: str) -> int:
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

        async def peak(self) -> int:
            return self.most

    return _Actor
