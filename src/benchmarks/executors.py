"""Where groups run: a local pool of long-lived worker processes (default), or Ray.

Both run the same function (``work.run_group``) on long-lived workers that compile the
regulatory block once, and both time a group from the moment a worker *starts* it, so a
sweep that queues never reports queueing as a timeout. A worker whose group overruns the
limit is killed and replaced (a hung call cannot hold the sweep).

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
from collections.abc import Callable, Iterator

from .cells import Group

__all__ = ["LocalPool", "Outcome", "RayExecutor"]

Outcome = tuple[Group, dict | None, str | None]  # (group, result, timeout/crash message)


def _worker(conn, llm, sys_path):
    sys.path[:0] = [p for p in sys_path if p not in sys.path]
    from .work import run_group, warm_up

    try:
        warm_up()  # compile once, before the first group's clock starts
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        group = conn.recv()
        if group is None:
            return
        try:
            conn.send(("ok", run_group(group, llm=llm)))
        except BaseException as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


def _timeout_message(limit_s: float) -> str:
    return f"timeout: group exceeded {limit_s:g} s after it started"


class LocalPool:
    """``workers`` processes (default: all cores), one group at a time each.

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

    def _spawn(self):
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker, args=(child, self.llm, self._path), daemon=True)
        p.start()
        child.close()
        return {"proc": p, "conn": parent, "group": None, "t0": 0.0, "ready": False}

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        todo = list(groups)
        self._failed_starts = 0
        slots = [self._spawn() for _ in range(min(self.workers, len(todo)))]
        try:
            while todo or any(s["group"] is not None for s in slots):
                for s in slots:
                    if s["ready"] and s["group"] is None and todo:
                        s["group"], s["t0"] = todo.pop(0), time.monotonic()
                        if on_start:
                            on_start(s["group"])
                        s["conn"].send(s["group"])
                waiting = [s for s in slots if s["group"] is not None or not s["ready"]]
                ready = mp.connection.wait([s["conn"] for s in waiting], timeout=0.2)
                for s in waiting:
                    g = s["group"]
                    if s["conn"] in ready:
                        try:
                            kind, payload = s["conn"].recv()
                        except EOFError:
                            kind, payload = "error", "worker process died"
                        if kind == "ready":
                            s["ready"] = True
                            continue
                        s["group"] = None
                        if g is None:  # died while starting: start another, a few times
                            self._failed_starts += 1
                            if self._failed_starts > 3:
                                raise RuntimeError(
                                    f"local pool: worker processes die at start ({payload})"
                                )
                            s.update(self._spawn())
                            continue
                        if kind == "ok":
                            yield g, payload, None
                        else:
                            yield g, None, payload
                        if not s["proc"].is_alive():
                            s.update(self._spawn())
                    elif g is not None and time.monotonic() - s["t0"] > self.timeout_s:
                        s["proc"].kill()
                        s["proc"].join()
                        s.update(self._spawn())
                        yield g, None, _timeout_message(self.timeout_s)
        finally:
            for s in slots:
                try:
                    s["conn"].send(None)
                except (BrokenPipeError, OSError):
                    pass
                s["proc"].join(timeout=2)
                if s["proc"].is_alive():
                    s["proc"].kill()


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
            env = {"env_vars": {"PYTHONPATH": os.pathsep.join([os.getcwd(), *_src_path()])}}
            if address:
                ray.init(address=address, log_to_driver=False, runtime_env=env)
            else:
                ray.init(
                    num_cpus=num_cpus,
                    include_dashboard=False,
                    log_to_driver=False,
                    runtime_env=env,
                )
        self.num_workers = num_cpus or int(ray.cluster_resources().get("CPU", 1))
        self.timeout_s = timeout_s
        self.llm = llm

    def _actor_class(self):
        ray = self.ray

        @ray.remote(num_cpus=1, max_restarts=0)
        class GroupWorker:
            def __init__(self, llm):
                self.llm = llm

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
        for _ in range(n):
            a = cls.remote(self.llm)
            pending_ready[a.ready.remote()] = a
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
                        a = cls.remote(self.llm)
                        pending_ready[a.ready.remote()] = a
                for ref, (a, g, t0) in list(running.items()):
                    if time.monotonic() - t0 > self.timeout_s:
                        running.pop(ref)
                        ray.kill(a)
                        self._release(g)
                        yield g, None, _timeout_message(self.timeout_s)
                        b = cls.remote(self.llm)
                        pending_ready[b.ready.remote()] = b
        finally:
            for a in idle:
                ray.kill(a)
            for a, _, _ in running.values():
                ray.kill(a)
            for a in pending_ready.values():
                ray.kill(a)


def _src_path() -> list[str]:
    """Where this package is imported from (an editable install's src/)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return [here]
