"""Where groups run: a local pool of long-lived worker processes (default), or Ray.

Both run the same function (``work.run_group``). The local pool enforces the per-group
wall-clock limit even when a call hangs: the parent kills the worker and starts another.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator

from .cells import Group

__all__ = ["LocalPool", "Outcome", "RayExecutor"]

Outcome = tuple[Group, dict | None, str | None]  # (group, result, timeout/crash message)


def _worker(conn, endpoint, cassette_path):
    from .work import run_group

    while True:
        group = conn.recv()
        if group is None:
            return
        try:
            conn.send(("ok", run_group(group, endpoint=endpoint, cassette_path=cassette_path)))
        except BaseException as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class LocalPool:
    """``workers`` processes (default: all cores), one group at a time each."""

    def __init__(
        self,
        *,
        workers: int | None = None,
        timeout_s: float = 1800.0,
        endpoint: dict | None = None,
        cassette_path: str | None = None,
    ) -> None:
        self.workers = workers or os.cpu_count() or 1
        self.timeout_s = timeout_s
        self.endpoint, self.cassette_path = endpoint, cassette_path
        self._ctx = mp.get_context("fork")

    def _spawn(self):
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(
            target=_worker, args=(child, self.endpoint, self.cassette_path), daemon=True
        )
        p.start()
        return {"proc": p, "conn": parent, "group": None, "t0": 0.0}

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        todo = list(groups)
        slots = [self._spawn() for _ in range(min(self.workers, len(todo)))]
        try:
            while todo or any(s["group"] is not None for s in slots):
                for s in slots:
                    if s["group"] is None and todo:
                        s["group"], s["t0"] = todo.pop(0), time.monotonic()
                        if on_start:
                            on_start(s["group"])
                        s["conn"].send(s["group"])
                busy = [s for s in slots if s["group"] is not None]
                ready = mp.connection.wait([s["conn"] for s in busy], timeout=0.2)
                for s in busy:
                    g = s["group"]
                    if s["conn"] in ready:
                        try:
                            kind, payload = s["conn"].recv()
                        except EOFError:
                            kind, payload = "error", "worker process died"
                        s["group"] = None
                        if kind == "ok":
                            yield g, payload, None
                        else:
                            yield g, None, payload
                        if not s["proc"].is_alive():
                            s.update(self._spawn())
                    elif time.monotonic() - s["t0"] > self.timeout_s:
                        s["proc"].kill()
                        s["proc"].join()
                        s.update(self._spawn())
                        yield g, None, f"timeout: group exceeded {self.timeout_s:g} s"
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
    """Ray tasks, on a local cluster (started here) or at ``address``."""

    def __init__(
        self,
        *,
        address: str | None = None,
        num_cpus: int | None = None,
        timeout_s: float = 1800.0,
        endpoint: dict | None = None,
        cassette_path: str | None = None,
    ) -> None:
        import ray

        self.ray = ray
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        self.timeout_s = timeout_s
        self.endpoint, self.cassette_path = endpoint, cassette_path

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        ray = self.ray

        @ray.remote(max_retries=0)
        def task(group, endpoint, cassette_path):
            from benchmarks.work import run_group

            return run_group(group, endpoint=endpoint, cassette_path=cassette_path)

        refs = {}
        for g in groups:
            if on_start:
                on_start(g)
            refs[task.remote(g, self.endpoint, self.cassette_path)] = (g, time.monotonic())
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                g, _ = refs.pop(ref)
                try:
                    yield g, ray.get(ref), None
                except Exception as exc:
                    yield g, None, f"{type(exc).__name__}: {exc}"
            for ref, (g, t0) in list(refs.items()):
                if time.monotonic() - t0 > self.timeout_s:
                    ray.cancel(ref, force=True)
                    refs.pop(ref)
                    yield g, None, f"timeout: group exceeded {self.timeout_s:g} s"
