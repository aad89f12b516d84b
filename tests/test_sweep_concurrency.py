"""LLM sweeps at the endpoint's speed: as many requests in flight as the endpoint takes, on
any number of cores, never more, and the same records as one request at a time."""

from __future__ import annotations

import pytest

from benchmarks.cells import Group
from benchmarks.executors import Job, Scheduler
from benchmarks.runner import run_sweep
from benchmarks.store import Store
from benchmarks.work import experiment_view
from conftest import child_processes
from scripted_openai import MODEL, ScriptedServer
from supervisors.llm.endpoints import EndpointSpec

LIMIT = 6  # requests in flight the endpoint takes (more than the machine's cores)
pytestmark = pytest.mark.xdist_group("sweep_concurrency")  # the module's sweep runs once


def _job(name: str, endpoint: str | None) -> Job:
    return Job((Group(name, (1.0, 0.5), "nominal", 0, ("hold",)),), endpoint=endpoint)


def test_scheduler_holds_a_core_per_cpu_job_and_an_endpoints_groups_per_limit():
    jobs = [_job("C0", None), _job("C2", "a"), _job("C2b", "a"), _job("C2c", "a"), _job("C1", None)]
    sch = Scheduler(jobs, {"a": 2})
    assert sch.take(core_free=True).groups[0].config == "C0"
    assert sch.take(core_free=False).groups[0].config == "C2"  # LLM groups need no core
    third = sch.take(core_free=False)
    assert third.groups[0].config == "C2b"
    assert sch.take(core_free=False) is None  # the endpoint's two are running; C1 needs a core
    assert sch.take(core_free=True).groups[0].config == "C1"
    sch.done(third)  # finished
    fourth = sch.take(core_free=False)
    assert fourth.groups[0].config == "C2c" and sch.llm["a"] == 2
    sch.again([fourth])  # its worker was killed: first in line again, off the running count
    assert sch.llm["a"] == 1 and sch.todo[0] is fourth


def _spec(server, limit: int) -> EndpointSpec:
    return EndpointSpec(
        name="scripted",
        base_url=server.base_url,
        model=MODEL,
        family="generic",
        max_concurrency=limit,
    )


def _sweep(out, server, limit: int, **kw):
    return run_sweep(
        "headline16",
        configs=["C2_v2"],
        seeds=1,
        out=out,
        endpoint=_spec(server, limit),
        horizon_min=5,
        workers=2,
        **kw,
    )


def _records(out) -> dict:
    """What the cells measured: the experiment's view, less the round-trip times and the
    address of the (ephemeral) server, which measure the run."""
    out_ = {}
    for r in Store(out).records():
        v = experiment_view(r)
        v.pop("llm_s")
        v["model"].pop("base_url")
        v["llm_cycles"] = [
            {k: x for k, x in c.items() if k != "latency_s"} for c in v["llm_cycles"]
        ]
        out_[r["cell_id"]] = v
    return out_


@pytest.fixture(scope="module")
def at_the_limit(tmp_path_factory):
    """headline16 (32 groups) with the endpoint taking LIMIT at once, on two workers: the
    server holds each request until LIMIT are in flight, so the peak is reached for sure."""
    out = tmp_path_factory.mktemp("limit")
    with ScriptedServer(hold_until=LIMIT, hold_timeout_s=120.0) as server:
        res = _sweep(out, server, LIMIT)
    return out, res, server


@pytest.mark.integration
def test_the_endpoints_limit_is_in_flight_on_two_workers_and_never_more(at_the_limit):
    _out, res, server = at_the_limit
    assert server.peak_reached.is_set() and server.max_in_flight == LIMIT
    assert res.failed_cells == 0 and len(res.ran) == 32
    assert server.requests == 32 * 5  # one cycle per arm, nothing sent twice


@pytest.mark.integration
def test_one_in_flight_gives_the_same_records(at_the_limit, tmp_path):
    out, _, _ = at_the_limit
    with ScriptedServer(latency_s=0.01) as server:
        res = _sweep(tmp_path, server, 1)
    assert server.max_in_flight == 1 and server.requests == 32 * 5
    assert res.failed_cells == 0
    assert _records(tmp_path) == _records(out)  # same cells, the same IAE to the last bit


HOLD_SUP = """
import numpy as np

class Hold:
    def reset(self, *, seed=None, info=None):
        pass
    def act(self, obs, info):
        return np.array([0.99, 0.01], np.float32)
"""


@pytest.mark.integration
def test_ray_keeps_the_limit_in_flight_too(tmp_path, monkeypatch):
    """On a cluster the sweep starts itself, beside an ``import:`` configuration from the
    working directory (its workers inherit the driver's path, with no runtime env)."""
    import ray

    (tmp_path / "hold_sup.py").write_text(HOLD_SUP)
    monkeypatch.chdir(tmp_path)
    try:
        with ScriptedServer(hold_until=4, hold_timeout_s=120.0) as server:
            res = run_sweep(
                "headline16",
                configs=["C2_v2", "import:hold_sup:Hold"],
                seeds=1,
                out=tmp_path / "out",
                endpoint=_spec(server, 4),
                horizon_min=5,
                executor="ray",
                workers=2,
            )
        assert server.peak_reached.is_set() and server.max_in_flight == 4
        assert res.failed_cells == 0 and len(res.ran) == 64
    finally:
        ray.shutdown()


def test_an_endpoints_groups_spread_over_the_workers():
    jobs = [_job(f"C2_{i}", "a") for i in range(5)] + [_job("C0", None)]
    sch = Scheduler(jobs, {"a": 4}, workers=2)
    assert sch.threads == 2
    first, w = sch.place({"w0": [], "w1": []})
    assert first.endpoint == "a"
    only = {"w0": [first, _job("x", "a")]}  # the one worker ready has its two threads busy
    job, w = sch.place(only)
    assert job.groups[0].config == "C0" and w == "w0"  # the CPU job fits; no LLM group
    job, w = sch.place({"w0": [_job("x", "a"), _job("y", "a")], "w1": []})
    assert w == "w1" and job.endpoint == "a"


def _pool_workers() -> list[int]:
    """This process's spawned pool workers."""
    return child_processes(b"spawn_main")


@pytest.mark.integration
def test_a_worker_killed_under_its_llm_groups_has_them_rerun_not_failed(tmp_path):
    import os
    import signal

    started, killed = [], []

    def kill_when_all_started(group):  # the fourth LLM group is being placed: kill a worker
        started.append(group.id)
        if len(started) == 4 and not killed:
            pid = _pool_workers()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    with ScriptedServer(latency_s=0.2) as server:
        res = run_sweep(
            "nominal",
            configs=["C2_v2", "C3_v2"],
            seeds=2,
            out=tmp_path,
            endpoint=_spec(server, 4),
            horizon_min=10,
            workers=2,
            on_start=kill_when_all_started,
        )
    assert killed and len(started) > 4  # the killed worker's groups were started again
    assert res.failed_cells == 0 and sorted(res.ran) == sorted(set(res.ran)) and len(res.ran) == 4
    assert all(r["status"] == "done" for r in Store(tmp_path).records())


def test_a_finished_group_lets_its_cassette_go(tmp_path):
    """A worker runs many groups in turn: each group's cassette (a replayed one holds its
    whole tape) went only with the worker."""
    from benchmarks.llm import LLMRuntime

    g = Group("C2_v2", (1.0, 0.5), "nominal", 0, ("F_step_+20pct",), horizon_min=5)
    with ScriptedServer() as server:
        spec = _spec(server, 1)
        kw = {"endpoints": {spec.name: spec}, "default": spec.name}
        Job((g,), endpoint=spec.name).run(LLMRuntime(**kw, record_dir=str(tmp_path)))
    replay = LLMRuntime(**kw, replay_dir=str(tmp_path))
    ((_, result),) = Job((g,)).run(replay)
    assert [r["status"] for r in result["records"]] == ["done"]
    assert replay.cassette(g.id).hits == 0  # opened anew: the finished group's went


def test_file_limiters_only_on_a_ray_cluster_the_sweep_starts_itself(monkeypatch):
    """A cluster that may span machines (``--address``, ``$RAY_ADDRESS``, a Ray already
    connected) gets limiter actors; the one the sweep starts here, file locks."""
    import ray

    import benchmarks.executors as ex
    from benchmarks.runner import _start_ray

    monkeypatch.setattr(ex, "init_ray", lambda **kw: None)  # nothing started
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert _start_ray("local", address=None, workers=None) is False
    assert _start_ray("ray", address=None, workers=2) is False
    assert _start_ray("ray", address="10.0.0.1:6379", workers=None) is True
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")
    assert _start_ray("ray", address=None, workers=None) is True
    monkeypatch.delenv("RAY_ADDRESS")
    monkeypatch.setattr(ray, "is_initialized", lambda: True)
    assert _start_ray("ray", address=None, workers=None) is True


def test_the_file_limiters_lock_files_go_with_the_sweep():
    """Each endpoint's lock files in a directory of the sweep's own, removed when it ends
    (they were left in the temporary directory, one per sweep)."""
    from benchmarks.llm import llm_runtime

    specs = [
        EndpointSpec(name=n, base_url="http://127.0.0.1:9/v1", model=MODEL, max_concurrency=2)
        for n in ("a/b", "c")
    ]
    with llm_runtime(["C2_v2"], endpoints=specs) as rt:
        roots = []
        for name in ("a/b", "c"):
            lim = rt.limiters[name]
            lim.release(lim.acquire())
            roots.append(lim.root)
            assert (lim.root / "slot0.lock").exists()
        assert roots[0] != roots[1] and roots[0].parent == roots[1].parent
    assert not roots[0].parent.exists()
