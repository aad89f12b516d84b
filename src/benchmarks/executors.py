"""Where groups run: a local pool of long-lived worker processes (default), the same pool
with the deterministic configurations batched on the vector env (:class:`BatchedPool`), or Ray.

One contract: ``run(groups, on_start=None)`` yields ``(group, result, error)`` as groups
finish (``result`` ``None`` with a timeout or crash message in ``error``). All run on
long-lived workers that compile the regulatory block once (with the driver's registered
configurations), and all time a group from the moment a worker *starts* it, so a sweep that
queues never reports queueing as a timeout. A worker whose group overruns the limit is killed
and replaced (a hung call cannot hold the sweep); the other groups it was running are run
again, not failed.

CPU work and waiting are scheduled apart (:class:`Scheduler`, one policy under every
executor): a deterministic group (or batch) holds a worker's core, one per worker; an LLM
group runs on a thread of any worker, as many at once as its endpoint takes requests in
flight (``llm_groups``, default the endpoint's ``max_concurrency``), so that a sweep keeps the
endpoint busy on any number of cores. The endpoint's limiter stays the one authority on what
is in flight. While an endpoint's breaker is open (an outage) the clocks of its groups stop.

The local pool starts its workers with the ``spawn`` method: a worker never inherits the
driver's threads or locks (the progress display, httpx pools, Ray), which ``fork`` would copy
in whatever state they were in.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing as mp
import multiprocessing.connection
import os
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from supervisors.llm.errors import EndpointOutageError

from .cells import Group
from .configs import get_config, register_config, registered
from .work import WORKER_DIED

__all__ = [
    "BatchedPool",
    "EndpointWatch",
    "Job",
    "LocalPool",
    "Outcome",
    "RayExecutor",
    "Scheduler",
    "init_ray",
]

Outcome = tuple[Group, dict | None, str | None]  # (group, result, timeout/crash message)

#: how often the driver reads the endpoints' health (s)
WATCH_EVERY_S = 1.0


@dataclass(frozen=True)
class Job:
    """What a worker runs at once: one group, or a batch of groups on one vector env.
    ``endpoint``: the LLM endpoint an LLM group waits on (it runs on a thread), else ``None``
    (the job holds a core)."""

    groups: tuple[Group, ...]
    batched: bool = False
    endpoint: str | None = None

    def run(self, llm) -> list[tuple[Group, dict]]:
        if self.batched:
            from .batched import run_batch

            return run_batch(list(self.groups))
        return [(g, _run_group(g, llm)) for g in self.groups]


def _run_group(group: Group, llm) -> dict:
    """One group, its cassette released after it (a worker runs many groups in turn)."""
    from .work import run_group

    try:
        return run_group(group, llm=llm)
    finally:
        if llm is not None:
            llm.end_group(group.id)


def endpoint_of(group: Group, llm) -> str | None:
    """The endpoint whose requests a group waits on (``None``: no request, CPU work — a
    deterministic config, or any config replayed from transcripts)."""
    cfg = get_config(group.config)
    if llm is None or not cfg.uses_llm or llm.replay_dir is not None:
        return None
    return llm.spec_for(cfg.endpoint).name


@dataclass
class Running:
    """A job on a worker: since when (``time.monotonic()``) and the outage seconds of its
    endpoint by then (its clock stops while the endpoint is down)."""

    job: Job
    t0: float
    paused0: float = 0.0


class Scheduler:
    """The jobs still to run and which may start where (one policy under every executor).

    A worker holds at most one CPU job and ``threads`` LLM groups: every endpoint's groups
    in flight, spread evenly over the workers (so that a worker ready first does not take
    them all, and their CPU work uses every core).

    Args:
        jobs: in the order they should run.
        caps: LLM groups in flight per endpoint.
        workers: how many workers run them.
    """

    def __init__(self, jobs: list[Job], caps: dict[str, int], *, workers: int = 1) -> None:
        self.todo: deque[Job] = deque(jobs)
        self.caps = caps
        self.threads = max(1, -(-sum(caps.values()) // max(1, workers)))
        self.llm = Counter()  # LLM groups running, per endpoint
        self.deaths: Counter = Counter()  # per group id: workers that died running it

    def place(self, loads: dict) -> tuple[Job, object] | None:
        """The next job to start and where: ``loads`` maps each ready worker to the jobs it
        runs. A CPU job goes to a worker whose core is free, an LLM group to one with a
        thread free; the least loaded first."""
        core = [w for w, jobs in loads.items() if not any(j.endpoint is None for j in jobs)]
        room = [
            w
            for w, jobs in loads.items()
            if sum(j.endpoint is not None for j in jobs) < self.threads
        ]
        job = self.take(core_free=bool(core), thread_free=bool(room))
        if job is None:
            return None
        return job, min(core if job.endpoint is None else room, key=lambda w: len(loads[w]))

    def take(self, *, core_free: bool, thread_free: bool = True) -> Job | None:
        """The first job that may start on a worker (with its core, a thread free or not)."""
        for i, job in enumerate(self.todo):
            ep = job.endpoint
            llm_ok = ep is not None and thread_free and self.llm[ep] < self.caps[ep]
            if (ep is None and core_free) or llm_ok:
                del self.todo[i]
                if ep is not None:
                    self.llm[ep] += 1
                return job
        return None

    def done(self, job: Job) -> None:
        if job.endpoint is not None:
            self.llm[job.endpoint] -= 1

    def again(self, jobs) -> None:
        """Jobs that must run again (their worker was killed or died), first in line."""
        for job in reversed(list(jobs)):
            self.done(job)
            self.todo.appendleft(job)

    def split(self, job: Job) -> None:
        """A batch that raised or overran: its groups run again one by one (each then ends
        as the ordinary per-group path ends it)."""
        self.todo.extendleft(Job((g,)) for g in reversed(job.groups))


def llm_caps(llm, llm_groups: int | None) -> dict[str, int]:
    """LLM groups in flight per endpoint: ``llm_groups``, or the endpoint's own limit (an
    LLM group has one request in flight at a time)."""
    if llm is None:
        return {}
    if llm_groups is not None and llm_groups < 1:
        raise ValueError(f"llm_groups must be ≥ 1, got {llm_groups}")
    return {n: llm_groups or s.max_concurrency for n, s in llm.endpoints.items()}


@dataclass
class EndpointWatch:
    """The driver's view of each endpoint's health, read every ``WATCH_EVERY_S``: requests in
    flight, requests per minute, its outages (start, end), and the outage seconds that stop
    its groups' clocks. Raises ``EndpointOutageError`` past the maximum outage."""

    llm: object = None
    on_health: Callable[[dict], None] | None = None
    paused_s: Counter = field(default_factory=Counter)
    outages: list[dict] = field(default_factory=list)
    _last: float = 0.0
    _open: dict = field(default_factory=dict)
    _seen: deque = field(default_factory=lambda: deque(maxlen=120))

    def poll(self, *, force: bool = False) -> None:
        now = time.monotonic()
        lims = getattr(self.llm, "limiters", None) or {}
        if not lims or (not force and now - self._last < WATCH_EVERY_S):
            return
        dt, self._last = (now - self._last if self._last else 0.0), now
        health = {n: lim.health() for n, lim in lims.items() if hasattr(lim, "health")}
        for name, h in health.items():
            self._track(name, h, now, dt)
        if self.on_health is not None:
            self.on_health(self._status(health, now))

    def _track(self, name: str, h: dict, now: float, dt: float) -> None:
        """The outage seconds that stop the clocks of an endpoint's groups."""
        if h["open_since"] is None:
            self._open.pop(name, None)
            return
        self.paused_s[name] += dt if name in self._open else 0.0
        self._open[name] = h["open_since"]

    def _status(self, health: dict, now: float) -> dict:
        self._seen.append((now, sum(h["answered"] + h["failed"] for h in health.values())))
        t_old, n_old = self._seen[0]
        rpm = 60.0 * (self._seen[-1][1] - n_old) / (now - t_old) if now > t_old else 0.0
        return {"endpoints": health, "requests_per_min": rpm}

    def close(self) -> None:
        """The sweep's outages as each endpoint's breaker kept them (exact, however short),
        and one still going at the end."""
        lims = getattr(self.llm, "limiters", None) or {}
        # (down past the maximum: its state is still there)
        health = {n: lim.health(check=False) for n, lim in lims.items() if hasattr(lim, "health")}
        self.outages = []
        for name, h in health.items():
            for start, end in h["outages"]:
                self.outages.append(_outage(name, start, end))
            if h["open_since"] is not None:
                self.outages.append(_outage(name, h["open_since"], None))
        if health and self.on_health is not None:  # the last view is the end state, not 1 s old
            self.on_health(self._status(health, time.monotonic()))


def _outage(name: str, start: float, end: float | None) -> dict:
    stop = time.time() if end is None else end
    return {
        "endpoint": name,
        "start": _iso(start),
        "end": None if end is None else _iso(end),
        "seconds": round(stop - start, 3),
    }


def _iso(t: float) -> str:
    from datetime import UTC, datetime

    return datetime.fromtimestamp(t, UTC).isoformat()


def _elapsed(r: Running, watch: EndpointWatch, now: float) -> float:
    """A job's seconds since it started, less its endpoint's outage since then."""
    paused = watch.paused_s[r.job.endpoint] - r.paused0 if r.job.endpoint else 0.0
    return now - r.t0 - paused


def _worker(conn, *, llm, sys_path, configs):
    sys.path[:0] = [p for p in sys_path if p not in sys.path]
    from .configs import register_config
    from .work import warm_up

    try:
        for c in configs:  # the driver's register_config(...) calls
            register_config(c, replace=True)
        warm_up()  # compile once, before the first group's clock starts
    except BaseException as exc:
        conn.send(("error", None, f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None, None))
    lock = threading.Lock()

    def run(jid: int, job: Job) -> None:
        try:
            msg = ("ok", jid, job.run(llm))
        except EndpointOutageError as exc:
            msg = ("outage", jid, str(exc))
        except BaseException as exc:
            msg = ("error", jid, f"{type(exc).__name__}: {exc}")
        with lock:
            try:
                conn.send(msg)
            except Exception as exc:  # e.g. a result that does not pickle: say so, not hang
                conn.send(("error", jid, f"result could not be sent: {type(exc).__name__}: {exc}"))

    while True:
        item = conn.recv()
        if item is None:
            return
        threading.Thread(target=run, args=item, daemon=True).start()


def _timeout_message(limit_s: float) -> str:
    return f"timeout: group exceeded {limit_s:g} s after it started"


class LocalPool:
    """``workers`` processes (default: all cores): one CPU job at a time each, and LLM groups
    on threads of any of them, up to ``llm_groups`` per endpoint.

    Args:
        workers: number of worker processes.
        timeout_s: per group, from the moment a worker starts it (an LLM group's clock stops
            while its endpoint is down).
        llm: the sweep's :class:`~benchmarks.llm.LLMRuntime` (or ``None``).
        llm_groups: LLM groups in flight per endpoint (default: its ``max_concurrency``).
        on_health: called with the endpoints' health about once a second (progress).
    """

    def __init__(
        self,
        *,
        workers: int | None = None,
        timeout_s: float = 1800.0,
        llm=None,
        llm_groups: int | None = None,
        on_health: Callable[[dict], None] | None = None,
    ):
        self.workers = workers or os.cpu_count() or 1
        self.timeout_s = timeout_s
        self.llm = llm
        self.caps = llm_caps(llm, llm_groups)
        self.watch = EndpointWatch(llm, on_health)
        self._ctx = mp.get_context("spawn")
        self._path = [os.getcwd(), *sys.path]
        self._ids = itertools.count()

    def jobs(self, groups: list[Group]) -> list[Job]:
        """The jobs that run ``groups``: here one per group."""
        return [Job((g,), endpoint=endpoint_of(g, self.llm)) for g in groups]

    def _spawn(self) -> dict:
        parent, child = self._ctx.Pipe()
        kw = {"llm": self.llm, "sys_path": self._path, "configs": registered()}
        p = self._ctx.Process(target=_worker, args=(child,), kwargs=kw, daemon=True)
        p.start()
        child.close()
        return {"proc": p, "conn": parent, "running": {}, "ready": False}

    def _start(self, slots: list[dict], sched: Scheduler, on_start) -> Iterator[Outcome]:
        """Start what may start, where the scheduler places it (a worker found dead on the
        way has its jobs run again)."""
        while True:
            loads = {i: [r.job for r in s["running"].values()] for i, s in enumerate(slots)}
            placed = sched.place({i: j for i, j in loads.items() if slots[i]["ready"]})
            if placed is None:
                return
            job, i = placed
            s = slots[i]
            jid = next(self._ids)
            s["running"][jid] = Running(job, time.monotonic(), self.watch.paused_s[job.endpoint])
            for g in job.groups if on_start else ():
                on_start(g)
            try:
                s["conn"].send((jid, job))
            except OSError:  # it died since the last look
                yield from self._died(s, sched)

    def _receive(self, s: dict, sched: Scheduler) -> Iterator[Outcome]:
        try:
            kind, jid, payload = s["conn"].recv()
        except (EOFError, OSError):  # a killed worker's pipe: EOF, or reset by peer
            kind, jid, payload = "died", None, WORKER_DIED
        if kind == "ready":
            s["ready"] = True
            return
        if not s["ready"]:  # died while starting: start another, a few times
            self._failed_starts += 1
            if self._failed_starts > 3:
                raise RuntimeError(f"local pool: worker processes die at start ({payload})")
            s.update(self._spawn())
            return
        if kind == "died":
            yield from self._died(s, sched)
            return
        job = s["running"].pop(jid).job
        if kind == "outage":
            raise EndpointOutageError(payload)
        sched.done(job)
        if kind == "ok":
            yield from ((g, result, None) for g, result in payload)
        else:
            yield from _ended(job, payload, sched)

    def _receive_or_drain(self, s: dict, slots: list[dict], sched: Scheduler) -> Iterator[Outcome]:
        """One message; an outage stops the sweep, but only once the results already
        waiting in every worker's pipe are yielded (committed: a group finished is not run
        again)."""
        try:
            yield from self._receive(s, sched)
        except EndpointOutageError:
            yield from self._drain(slots, sched)
            raise

    def _drain(self, slots: list[dict], sched: Scheduler) -> Iterator[Outcome]:
        """Every message already waiting (further outages among them add nothing)."""
        while ready := mp.connection.wait([s["conn"] for s in slots if s["running"]], 0):
            for s in slots:
                if s["conn"] in ready:
                    with contextlib.suppress(EndpointOutageError):
                        yield from self._receive(s, sched)

    def _died(self, s: dict, sched: Scheduler) -> Iterator[Outcome]:
        """A worker died (killed, out of memory): its jobs run again, once; a group that was
        on a dying worker twice fails."""
        jobs = [r.job for r in s["running"].values()]
        s.update(self._spawn())
        again = []
        for job in jobs:
            sched.deaths.update(g.id for g in job.groups)
            if any(sched.deaths[g.id] > 1 for g in job.groups):
                sched.done(job)
                yield from _ended(job, WORKER_DIED, sched)
            else:
                again.append(job)
        sched.again(again)

    def _overran(self, s: dict, sched: Scheduler, now: float) -> Iterator[Outcome]:
        """A job past the limit: kill its worker; the worker's other jobs run again."""
        over = [j for j, r in s["running"].items() if _elapsed(r, self.watch, now) > self.timeout_s]
        if not over:
            return
        running = s["running"]
        s["proc"].kill()
        s["proc"].join()
        s.update(self._spawn())
        for jid in over:
            job = running.pop(jid).job
            sched.done(job)
            yield from _ended(job, _timeout_message(self.timeout_s), sched)
        sched.again(r.job for r in running.values())

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        jobs = self.jobs(groups)
        n = min(self.workers, len(jobs))
        sched = Scheduler(jobs, self.caps, workers=n)
        self._failed_starts = 0
        slots = [self._spawn() for _ in range(n)]
        try:
            while sched.todo or any(s["running"] for s in slots):
                self.watch.poll()
                yield from self._start(slots, sched, on_start)
                waiting = [s for s in slots if s["running"] or not s["ready"]]
                ready = mp.connection.wait([s["conn"] for s in waiting], timeout=0.2)
                now = time.monotonic()
                for s in waiting:
                    if s["conn"] in ready:
                        yield from self._receive_or_drain(s, slots, sched)
                    else:
                        yield from self._overran(s, sched, now)
        finally:
            self.watch.close()
            for s in slots:
                _stop(s)


def _ended(job: Job, error: str, sched: Scheduler) -> Iterator[Outcome]:
    """A job that raised or overran: a batch's groups run again one by one, a single group
    fails with ``error``."""
    if job.batched:
        sched.split(job)
        return
    yield job.groups[0], None, error


def _stop(s: dict) -> None:
    try:
        s["conn"].send(None)
    except (BrokenPipeError, OSError):
        pass
    s["proc"].join(timeout=0 if s["running"] else 2)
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
        single = super().jobs([g for g in groups if not batchable(g)])
        return [Job(tuple(b), batched=True) for b in batches(vec)] + single


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    """A ``host:port`` (or ``ray://host:port``) that accepts a connection, else one line:
    Ray itself retries an unreachable GCS for minutes, printing warnings. ``auto`` and other
    forms are left to Ray."""
    import socket

    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(
            f"no Ray cluster answers at {address} ({exc.strerror or exc}); start one there "
            "(`ray start --head`) or leave --address out to start one on this machine"
        ) from None


def init_ray(*, address: str | None = None, num_cpus: int | None = None):
    """Ray, connected to the cluster at ``address`` or to a local one started here (once per
    process: whatever first touches Ray — the limiter actors of a sweep at ``address`` — must
    come after this, or Ray would start a default local cluster of its own and ``address`` be
    ignored)."""
    from columna_gym.extras import require

    ray = require("ray", "sweep")
    if not ray.is_initialized():
        # the driver's directory travels with the job, so import:module:Class resolves
        src = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # an editable src/
        path = os.pathsep.join([os.getcwd(), src])
        if address:  # a cluster started elsewhere: the path travels as the job's runtime env
            _reachable(address)
            env = {"env_vars": {"PYTHONPATH": path}}
            ray.init(address=address, log_to_driver=False, runtime_env=env)
        else:
            # a cluster of our own inherits this environment: no runtime env, so the workers
            # Ray starts with the cluster serve the actors (a runtime env starts new ones:
            # +4.5 s before the first group on 2 cores)
            with _environ(
                PYTHONPATH=os.pathsep.join(filter(None, [path, os.getenv("PYTHONPATH")]))
            ):
                ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    return ray


@contextlib.contextmanager
def _environ(**values: str):
    """``os.environ`` with ``values`` set, restored after."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class RayExecutor:
    """A pool of Ray actors, on a local cluster (started here) or at ``address``.

    One actor per CPU of the cluster (or ``num_cpus``), scheduled as the local pool's
    workers (:class:`Scheduler`): a CPU job per actor, LLM groups on an actor's threads. A
    group is timed from when an actor takes it. An actor that overruns is killed
    (``ray.kill``) and replaced, the group's limiter slots are returned (a limiter actor's by
    the driver; file locks when the killed actor's process exits), and the actor's other
    groups run again.
    """

    def __init__(
        self,
        *,
        address: str | None = None,
        num_cpus: int | None = None,
        timeout_s: float = 1800.0,
        llm=None,
        llm_groups: int | None = None,
        on_health: Callable[[dict], None] | None = None,
    ) -> None:
        ray = init_ray(address=address, num_cpus=num_cpus)
        self.ray = ray
        self.num_workers = num_cpus or int(ray.cluster_resources().get("CPU", 1))
        self.timeout_s = timeout_s
        self.llm = llm
        self.caps = llm_caps(llm, llm_groups)
        self.watch = EndpointWatch(llm, on_health)

    def _actor_class(self, threads: int):
        ray = self.ray

        # threads per actor: its CPU job and its share of every endpoint's LLM groups
        @ray.remote(num_cpus=1, max_restarts=0, max_concurrency=1 + threads)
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
                from benchmarks.executors import _run_group

                return _run_group(group, self.llm)

        return GroupWorker

    def _release(self, group: Group) -> None:
        for lim in self.llm.limiters.values() if self.llm else ():
            if hasattr(lim, "release_owner"):
                lim.release_owner(group.id)

    def run(
        self, groups: list[Group], on_start: Callable[[Group], None] | None = None
    ) -> Iterator[Outcome]:
        jobs = [Job((g,), endpoint=endpoint_of(g, self.llm)) for g in groups]
        n = max(1, min(self.num_workers, len(jobs)))
        sched = Scheduler(jobs, self.caps, workers=n)
        self._cls = self._actor_class(sched.threads)
        self._pending: dict = {}  # ready ref -> actor
        self._load: dict = {}  # actor ready -> the refs of what it runs
        for _ in range(n):
            self._new_actor()
        running: dict = {}  # ref -> (actor, Running)
        try:
            while sched.todo or running:
                self.watch.poll()
                self._admit_ready()
                self._start(sched, running, on_start)
                if not running:
                    time.sleep(0.05)
                    continue
                done, _ = self.ray.wait(list(running), num_returns=1, timeout=0.2)
                for ref in done:
                    yield from self._finished_or_drain(ref, running, sched)
                yield from self._overran(running, sched, time.monotonic())
        finally:
            self.watch.close()
            for a in [*self._load, *self._pending.values()]:
                self.ray.kill(a)

    def _new_actor(self) -> None:
        a = self._cls.remote(self.llm, registered())
        self._pending[a.ready.remote()] = a

    def _admit_ready(self) -> None:
        if self._pending:
            done, _ = self.ray.wait(list(self._pending), num_returns=len(self._pending), timeout=0)
            for ref in done:
                self._load[self._pending.pop(ref)] = set()

    def _start(self, sched: Scheduler, running: dict, on_start) -> None:
        while True:
            loads = {a: [running[r][1].job for r in refs] for a, refs in self._load.items()}
            placed = sched.place(loads)
            if placed is None:
                return
            job, a = placed
            if on_start:
                on_start(job.groups[0])
            ref = a.run.remote(job.groups[0])
            running[ref] = (a, Running(job, time.monotonic(), self.watch.paused_s[job.endpoint]))
            self._load[a].add(ref)

    def _finished_or_drain(self, ref, running: dict, sched: Scheduler) -> Iterator[Outcome]:
        """:meth:`_finished`; an outage stops the sweep, but only once the groups other
        actors have already finished are yielded (committed: not run again)."""
        try:
            yield from self._finished(ref, running, sched)
        except EndpointOutageError:
            ready = self.ray.wait(list(running), num_returns=len(running), timeout=0)[0]
            for other in ready:
                if other in running:  # a dead actor's other refs went with it (_lost)
                    with contextlib.suppress(EndpointOutageError):
                        yield from self._finished(other, running, sched)
            raise

    def _finished(self, ref, running: dict, sched: Scheduler) -> Iterator[Outcome]:
        a, r = running.pop(ref)
        self._load.get(a, set()).discard(ref)
        g = r.job.groups[0]
        try:
            result = self.ray.get(ref)
        except EndpointOutageError as exc:  # Ray's wrapper carries the remote traceback
            raise EndpointOutageError(str(getattr(exc, "cause", None) or exc)) from None
        except self.ray.exceptions.RayActorError:  # the actor died: its groups run again
            yield from self._lost(a, running, sched, extra=[r.job])
            return
        except Exception as exc:
            sched.done(r.job)
            self._release(g)
            yield g, None, f"{type(exc).__name__}: {exc}"
            return
        sched.done(r.job)
        yield g, result, None

    def _lost(self, a, running: dict, sched: Scheduler, *, extra=()) -> Iterator[Outcome]:
        """An actor gone (killed or died): the groups it ran run again, once."""
        jobs = [*extra, *(running.pop(ref)[1].job for ref in self._load.pop(a, set()))]
        self.ray.kill(a)
        self._new_actor()
        again = []
        for job in jobs:
            self._release(job.groups[0])
            sched.deaths[job.groups[0].id] += 1
            if sched.deaths[job.groups[0].id] > 1:
                sched.done(job)
                yield job.groups[0], None, WORKER_DIED
            else:
                again.append(job)
        sched.again(again)

    def _overran(self, running: dict, sched: Scheduler, now: float) -> Iterator[Outcome]:
        for a in list(self._load):
            refs = self._load[a]
            over = [
                ref for ref in refs if _elapsed(running[ref][1], self.watch, now) > self.timeout_s
            ]
            if not over:
                continue
            for ref in over:
                job = running.pop(ref)[1].job
                refs.discard(ref)
                sched.done(job)
                self._release(job.groups[0])
                yield job.groups[0], None, _timeout_message(self.timeout_s)
            others = [running.pop(ref)[1].job for ref in self._load.pop(a)]
            self.ray.kill(a)
            self._new_actor()
            for job in others:
                self._release(job.groups[0])
            sched.again(others)
