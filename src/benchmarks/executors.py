"""Where groups run: a local pool of long-lived worker processes (default), the same pool
with the deterministic configurations batched on the vector env (:class:`BatchedPool`), or Ray.

One contract: ``run(groups, on_start=None)`` yields ``(group, result, error)`` as groups
finish (``result`` ``None`` with a timeout or crash message in ``error``). All run on
long-lived workers that compile the regulatory block once (with the driver's registered
configurations), and all time a group from the moment a worker *starts* it, so a sweep that
queues never reports queueing as a timeout. A worker whose group overruns the limit is killed
and replaced (a hung call cannot hold the sweep).

The local pool starts its workers with the ``spawn`` method: a worker never inherits the
driver's threads or locks (the progress display, httpx pools, Ray), which ``fork`` would copy
in whatever state they were in.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from .cells import Group
from .configs import register_config, registered

__all__ = ["BatchedPool", "Job", "LocalPool", "Outcome", "RayExecutor"]

Outcome = tuple[Group, dict | None, str | None]  # (group, result, timeout/crash message)


@dataclass(frozen=True)
class Job:
    """What a worker runs at once: one group, or a batch of groups on one vector env."""

    groups: tuple[Group, ...]
    batched: bool = False

    def run(self, llm) -> list[tuple[Group, dict]]:
        if self.batched:
            from .batched import run_batch

            return run_batch(list(self.groups))
        from .work import run_group

        return [(g, run_group(g, llm=llm)) for g in self.groups]


def _worker(conn, *, llm, sys_path, configs):
    sys.path[:0] = [p for p in sys_path if p not in sys.path]
    from .configs import register_config
    from .work import warm_up

    try:
        for c in configs:  # the driver's register_config(...) calls
            register_config(c, replace=True)
        warm_up()  # compile once, before the first group's clock starts
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        job = conn.recv()
        if job is None:
            return
        try:
            conn.send(("ok", job.run(llm)))
        except BaseException as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


def _timeout_message(limit_s: float) -> str:
    return f"timeout: group exceeded {limit_s:g} s after it started"


class LocalPool:
    """``workers`` processes (default: all cores), one job at a time each.

    Args:
        workers: number of worker processes.
        timeout_s: per group, from the moment a worker starts it.
        llm: the sweep's :class:`~benchmarks.llm.LLMRuntime` (or ``None``).
    """

    def __init__(self, *, workers: int | None = None, timeout_s: float = 1800.0, llm=None):
        self.workers = workers or os.cpu_count() or 1
        self.timeout_s = timeout_s
        self.llm = llm
        self._ctx = mp.get_context("spawn")
        self._path = [os.getcwd(), *sys.path]

    def jobs(self, groups: list[Group]) -> list[Job]:
        """The jobs that run ``groups``: here one per group."""
        return [Job((g,)) for g in groups]

    def _spawn(self):
        parent, child = self._ctx.Pipe()
        kw = {"llm": self.llm, "sys_path": self._path, "configs": registered()}
        p = self._ctx.Process(target=_worker, args=(child,), kwargs=kw, daemon=True)
        p.start()
        child.close()
        return {"proc": p, "conn": parent, "job": None, "t0": 0.0, "ready": False}

    def _start(self, slots: list[dict], todo: deque, on_start) -> None:
        for s in slots:
            if s["ready"] and s["job"] is None and todo:
                s["job"], s["t0"] = todo.popleft(), time.monotonic()
                for g in s["job"].groups if on_start else ():
                    on_start(g)
                s["conn"].send(s["job"])

    def _ended(self, job: Job, error: str, todo: deque) -> Iterator[Outcome]:
        """A job that raised or overran: a batch's groups run again one by one (each then
        ends as the ordinary per-group path ends it), a single group fails."""
        if job.batched:
            todo.extendleft(Job((g,)) for g in reversed(job.groups))
            return
        yield job.groups[0], None, error

    def _receive(self, s: dict, todo: deque) -> Iterator[Outcome]:
        job = s["job"]
        try:
            kind, payload = s["conn"].recv()
        except EOFError:
            kind, payload = "error", "worker process died"
        if kind == "ready":
            s["ready"] = True
            return
        s["job"] = None
        if job is None:  # died while starting: start another, a few times
            self._failed_starts += 1
            if self._failed_starts > 3:
                raise RuntimeError(f"local pool: worker processes die at start ({payload})")
            s.update(self._spawn())
            return
        if kind == "ok":
            yield from ((g, result, None) for g, result in payload)
        else:
            yield from self._ended(job, payload, todo)
        if not s["proc"].is_alive():
            s.update(self._spawn())

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        todo = deque(self.jobs(groups))
        self._failed_starts = 0
        slots = [self._spawn() for _ in range(min(self.workers, len(todo)))]
        try:
            while todo or any(s["job"] is not None for s in slots):
                self._start(slots, todo, on_start)
                waiting = [s for s in slots if s["job"] is not None or not s["ready"]]
                ready = mp.connection.wait([s["conn"] for s in waiting], timeout=0.2)
                for s in waiting:
                    if s["conn"] in ready:
                        yield from self._receive(s, todo)
                    elif s["job"] is not None and time.monotonic() - s["t0"] > self.timeout_s:
                        job, s["job"] = s["job"], None
                        s["proc"].kill()
                        s["proc"].join()
                        s.update(self._spawn())
                        yield from self._ended(job, _timeout_message(self.timeout_s), todo)
        finally:
            for s in slots:
                try:
                    s["conn"].send(None)
                except (BrokenPipeError, OSError):
                    pass
                s["proc"].join(timeout=2)
                if s["proc"].is_alive():
                    s["proc"].kill()


class BatchedPool(LocalPool):
    """The local pool, with the groups of batchable configurations (``Config.batchable``, on
    the conditions the vector env runs: ``batched.VECTOR_CONDITIONS``) run in batches of up
    to 64 rows on the native vector env, one batch per job; the other groups one by one.

    A batch is timed as each of its groups (``timeout_s`` from the moment a worker starts
    it). A batch that raises or overruns is not recorded: its groups run again one by one,
    through the ordinary per-group path, so that a group that raises gets the failure record
    of its exception's class and one that overruns a timeout record, and the others finish.
    """

    def jobs(self, groups: list[Group]) -> list[Job]:
        from .batched import batchable, batches

        vec = [g for g in groups if batchable(g)]
        single = [Job((g,)) for g in groups if not batchable(g)]
        return [Job(tuple(b), batched=True) for b in batches(vec)] + single


class RayExecutor:
    """A pool of Ray actors, on a local cluster (started here) or at ``address``.

    One actor per CPU of the cluster (or ``num_cpus``); a group is timed from when an idle
    actor takes it. An actor that overruns is killed (``ray.kill``) and replaced, and the
    group's limiter slots are returned.
    """

    def __init__(
        self,
        *,
        address: str | None = None,
        num_cpus: int | None = None,
        timeout_s: float = 1800.0,
        llm=None,
    ) -> None:
        from columna_gym.extras import require

        ray = require("ray", "sweep")
        self.ray = ray
        if not ray.is_initialized():
            # the driver's directory travels with the job, so import:module:Class resolves
            src = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # an editable src/
            path = os.pathsep.join([os.getcwd(), src])
            kw = {"log_to_driver": False, "runtime_env": {"env_vars": {"PYTHONPATH": path}}}
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=num_cpus, include_dashboard=False, **kw)
        self.num_workers = num_cpus or int(ray.cluster_resources().get("CPU", 1))
        self.timeout_s = timeout_s
        self.llm = llm

    def _actor_class(self):
        ray = self.ray

        @ray.remote(num_cpus=1, max_restarts=0)
        class GroupWorker:
            def __init__(self, llm, configs):
                self.llm = llm
                for c in configs:  # the driver's register_config(...) calls
                    register_config(c, replace=True)

            def ready(self) -> bool:
                from benchmarks.work import warm_up

                warm_up()
                return True

            def run(self, group):
                from benchmarks.work import run_group

                return run_group(group, llm=self.llm)

        return GroupWorker

    def _release(self, group: Group) -> None:
        for lim in self.llm.limiters.values() if self.llm else ():
            if hasattr(lim, "release_owner"):
                lim.release_owner(group.id)

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        ray = self.ray
        cls = self._actor_class()
        todo = list(groups)
        n = max(1, min(self.num_workers, len(todo)))
        pending_ready = {}

        def start() -> None:  # an actor, ready once it has compiled
            a = cls.remote(self.llm, registered())
            pending_ready[a.ready.remote()] = a

        for _ in range(n):
            start()
        idle: list = []
        running: dict = {}  # ref -> (actor, group, t0)
        try:
            while todo or running:
                if pending_ready:
                    done, _ = ray.wait(
                        list(pending_ready), num_returns=len(pending_ready), timeout=0
                    )
                    for ref in done:
                        idle.append(pending_ready.pop(ref))
                while idle and todo:
                    a, g = idle.pop(), todo.pop(0)
                    if on_start:
                        on_start(g)
                    running[a.run.remote(g)] = (a, g, time.monotonic())
                if not running:
                    time.sleep(0.05)
                    continue
                ready, _ = ray.wait(list(running), num_returns=1, timeout=0.2)
                for ref in ready:
                    a, g, _ = running.pop(ref)
                    try:
                        yield g, ray.get(ref), None
                        idle.append(a)
                    except Exception as exc:
                        self._release(g)
                        yield g, None, f"{type(exc).__name__}: {exc}"
                        start()
                for ref, (a, g, t0) in list(running.items()):
                    if time.monotonic() - t0 > self.timeout_s:
                        running.pop(ref)
                        ray.kill(a)
                        self._release(g)
                        yield g, None, _timeout_message(self.timeout_s)
                        start()
        finally:
            for a in [*idle, *(r[0] for r in running.values()), *pending_ready.values()]:
                ray.kill(a)
