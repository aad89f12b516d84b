"""An endpoint's circuit breaker: a sweep waits out an outage (no cell failed, the outage
recorded and shown), stops cleanly past the maximum outage and resumes; an endpoint that never
answered stops the sweep at once."""

from __future__ import annotations

import multiprocessing.connection as mpc
import pickle
import threading

import pytest

from benchmarks.cells import Group
from benchmarks.cli import main
from benchmarks.executors import LocalPool
from benchmarks.runner import run_sweep
from benchmarks.store import Store
from scripted_openai import MODEL, ScriptedServer
from supervisors.llm.client import RetryPolicy
from supervisors.llm.endpoints import EndpointSpec
from supervisors.llm.errors import EndpointOutageError
from supervisors.llm.limits import Breaker, FileLimiter, OutagePolicy

POLICY = OutagePolicy(failures_to_open=3, probe_initial_s=1.0, probe_max_s=4.0, max_outage_s=60)
FAST_RETRY = RetryPolicy(backoff_initial_s=0.05, backoff_max_s=0.2, jitter_s=0.0)


def test_breaker_opens_after_a_run_of_failures_and_probes_with_backoff():
    b = Breaker()
    b.report(True, 0.0, POLICY)
    for t in (1.0, 2.0):
        b.report(False, t, POLICY)
    assert b.open_since is None and b.admit(2.0, POLICY, "x")  # two in a row: still closed
    b.report(False, 3.0, POLICY)
    assert b.open_since == 3.0 and b.next_probe == 4.0
    assert not b.admit(3.5, POLICY, "x")  # before the probe time: nothing goes
    assert b.admit(4.0, POLICY, "x")  # the probe
    assert not b.admit(4.1, POLICY, "x")  # one probe at a time
    b.report(False, 5.0, POLICY)  # the probe failed: twice the wait
    assert b.next_probe == 7.0 and not b.admit(6.9, POLICY, "x")
    assert b.admit(7.0, POLICY, "x")
    b.report(False, 8.0, POLICY)
    b.admit(12.0, POLICY, "x")
    b.report(False, 12.0, POLICY)
    assert b.next_probe == 16.0  # capped at probe_max_s
    b.report(True, 20.0, POLICY)
    assert b.open_since is None and b.outages == [[3.0, 20.0]] and b.consecutive == 0


def test_a_success_between_failures_keeps_it_closed():
    b = Breaker()
    for ok in (True, False, False, True, False, False):
        b.report(ok, 1.0, POLICY)
    assert b.open_since is None and b.failed == 4 and b.answered == 2


def test_a_lost_probe_lets_another_go():
    b = Breaker(answered=1)
    pol = OutagePolicy(failures_to_open=1, probe_initial_s=1.0, probe_timeout_s=10.0)
    b.report(False, 0.0, pol)
    assert b.admit(1.0, pol, "x") and not b.admit(5.0, pol, "x")
    assert b.admit(11.5, pol, "x")  # the first probe's worker never reported


def test_past_the_maximum_outage_and_never_answered_are_named_errors():
    b = Breaker(answered=5)
    pol = OutagePolicy(failures_to_open=1, max_outage_s=30.0)
    b.report(False, 100.0, pol)
    b.admit(129.0, pol, "ep")
    with pytest.raises(EndpointOutageError, match=r"ep unreachable since .* maximum outage of 30"):
        b.admit(131.0, pol, "ep")
    fresh = Breaker()
    fresh.report(False, 0.0, pol, reached=False)  # connection refused
    with pytest.raises(EndpointOutageError, match="ep never answered: 1 attempts"):
        fresh.admit(0.0, pol, "ep")


def test_a_server_answering_503_while_it_loads_is_up_not_never_answered():
    b = Breaker()
    pol = OutagePolicy(failures_to_open=2, probe_initial_s=1.0)
    for t in (0.0, 0.1):
        b.report(False, t, pol, reached=True)  # 503 "Loading model"
    assert b.open_since == 0.1 and not b.admit(0.5, pol, "ep")  # waits, does not stop
    assert b.admit(1.1, pol, "ep")


def test_failures_of_requests_sent_before_the_outage_do_not_back_the_probe_off():
    b = Breaker(answered=1)
    pol = OutagePolicy(failures_to_open=1, probe_initial_s=1.0, probe_max_s=30.0)
    b.report(False, 0.0, pol)  # opens: first probe at 1.0
    for _ in range(15):  # the other requests in flight fail too
        b.report(False, 0.2, pol)
    assert b.next_probe == 1.0 and b.probe_s == 1.0
    assert b.admit(1.0, pol, "ep")
    b.report(False, 1.5, pol)  # the probe's own failure
    assert b.probe_s == 2.0 and b.next_probe == 3.5


def test_every_handle_of_a_file_limiter_shares_one_breaker(tmp_path):
    lim = FileLimiter(max_concurrency=2, root=tmp_path, name="ep", outage=POLICY)
    other = pickle.loads(pickle.dumps(lim))  # what a worker process holds
    lim.report(True)
    for _ in range(3):
        other.report(False)
    assert lim.outage_since() is not None
    h = lim.health()
    assert (h["answered"], h["failed"], h["in_flight"]) == (1, 3, 0)
    assert h["open_since"] is not None and h["next_probe"] > h["open_since"]
    lim.report(True)
    assert other.outage_since() is None and len(other.health()["outages"]) == 1


def test_in_flight_counts_held_slots_across_handles(tmp_path):
    lim = FileLimiter(max_concurrency=3, root=tmp_path)
    other = pickle.loads(pickle.dumps(lim))
    a, b = lim.acquire(), other.acquire()
    assert a != b and lim.health()["in_flight"] == 2
    other.release(b)
    assert lim.health()["in_flight"] == 1


def _spec(server) -> EndpointSpec:
    return EndpointSpec(
        name="scripted", base_url=server.base_url, model=MODEL, family="generic", max_concurrency=2
    )


def _sweep(out, server, **kw):
    return run_sweep(
        "nominal",
        configs=["C2_v2", "C3_v2"],
        seeds=1,
        out=out,
        endpoint=_spec(server),
        horizon_min=15,
        retry=FAST_RETRY,
        **kw,
    )


@pytest.mark.integration
def test_an_outage_is_waited_out_recorded_and_shown(tmp_path):
    seen = []
    with ScriptedServer(down_after=8, down_s=6.0) as server:
        res = _sweep(tmp_path, server, outage=POLICY, on_health=seen.append)
        assert server.outages, "the server never went down"
    assert res.failed_cells == 0 and len(res.ran) == 2
    recs = Store(tmp_path).records()
    assert len(recs) == 10 and all(r["status"] == "done" for r in recs)
    (outage,) = Store(tmp_path).runs()[-1]["outages"]
    assert outage["endpoint"] == "scripted" and outage["end"] > outage["start"]
    assert any(s["endpoints"]["scripted"]["open_since"] is not None for s in seen)
    assert seen[-1]["endpoints"]["scripted"]["open_since"] is None


@pytest.mark.integration
def test_an_outage_past_the_maximum_stops_cleanly_and_the_rerun_resumes(tmp_path, capsys):
    short = OutagePolicy(failures_to_open=2, probe_initial_s=0.5, max_outage_s=3.0)
    with ScriptedServer(down_after=20, down_s=3600.0) as server:
        port = server.port
        with pytest.raises(EndpointOutageError, match="scripted unreachable since"):
            _sweep(tmp_path, server, outage=short)
    st = Store(tmp_path)
    assert st.runs()[-1]["interrupted"] == "EndpointOutageError"
    assert all(r["status"] == "done" for r in st.records())  # nothing failed was stored
    stored = len(st.records())
    with ScriptedServer(port=port) as back:
        res = _sweep(tmp_path, back, outage=short)
    assert res.failed_cells == 0 and len(st.records()) == 10
    assert len(res.skipped) * 5 == stored


@pytest.mark.integration
def test_an_endpoint_that_never_answered_stops_the_sweep_at_once(tmp_path, capsys):
    with ScriptedServer() as server:
        url = server.base_url
    args = ["run", "nominal", "--configs", "C2_v2", "--seeds", "1", "--horizon-min", "5"]
    args += ["--llm-base-url", url, "--llm-model", MODEL, "--llm-family", "generic"]
    code = main([*args, "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "EndpointOutageError" in err[-1] and "never answered" in err[-1]
    assert Store(tmp_path).records() == []


def test_an_unreachable_endpoint_is_a_retryable_failure_class():
    from benchmarks.work import RETRYABLE, classify_failure
    from supervisors.llm.errors import LLMEndpointUnreachableError, LLMTimeoutError

    assert classify_failure(LLMEndpointUnreachableError("refused")) == "unreachable"
    assert classify_failure(LLMTimeoutError("slow")) == "timeout"
    assert {"unreachable", "timeout"} <= set(RETRYABLE)
    assert RetryPolicy().retryable(LLMEndpointUnreachableError("refused"))
    assert not RetryPolicy(transport=False).retryable(LLMEndpointUnreachableError("refused"))


def _scripted_worker(self) -> dict:
    """A pool worker on a thread (the error path: an outage on one of two workers): the
    group of seed 0 reports its endpoint down past the maximum, any other finishes."""
    parent, child = mpc.Pipe()

    def serve():
        child.send(("ready", None, None))
        while (item := child.recv()) is not None:
            jid, job = item
            g = job.groups[0]
            if g.seed == 0:
                child.send(("outage", jid, "LLM endpoint scripted unreachable since 12:00:00"))
            else:
                child.send(("ok", jid, [(g, {"records": [], "traj": {}})]))

    threading.Thread(target=serve, daemon=True).start()

    class Thread:  # the process handle the pool stops
        def kill(self): ...
        def join(self, timeout=None): ...
        def is_alive(self):
            return False

    return {"proc": Thread(), "conn": parent, "running": {}, "ready": False}


def test_an_outage_stops_the_pool_only_after_the_finished_groups_waiting_are_yielded(
    monkeypatch,
):
    """The first worker to report an outage stopped the receive loop: a group another worker
    had finished, its result waiting in the pipe, was never committed (and ran again)."""
    real_wait = mpc.wait

    def wait_for_all(conns, timeout=None):  # as if the driver had been busy a moment
        if timeout:
            for c in conns:
                real_wait([c], 30)
        return real_wait(conns, timeout)

    monkeypatch.setattr(LocalPool, "_spawn", _scripted_worker)
    monkeypatch.setattr(mpc, "wait", wait_for_all)
    groups = [Group("C0", (1.0, 0.5), "target_acquisition", s, ("nominal",)) for s in (0, 1)]
    got = []
    with pytest.raises(EndpointOutageError, match="scripted unreachable"):
        for g, result, error in LocalPool(workers=2).run(groups):
            got.append((g.seed, result is not None, error))
    assert got == [(1, True, None)]


def test_an_outage_stops_ray_only_after_the_groups_other_actors_finished_are_yielded():
    """The Ray executor's twin of the pool's rule: one actor's outage raised at once, and a
    group another actor had finished was never committed. Ray's API is stood in for (an
    error path: the outage), the executor's own bookkeeping is the real one."""
    from benchmarks.executors import Job, RayExecutor, Running, Scheduler

    groups = [Group("C0", (1.0, 0.5), "target_acquisition", s, ("nominal",)) for s in (0, 1)]
    jobs = [Job((g,)) for g in groups]

    class Ray:  # refs "down" and "done": one raising the outage, one finished
        class exceptions:
            RayActorError = RuntimeError

        def get(self, ref):
            if ref == "down":
                raise EndpointOutageError("ep unreachable")
            return {"seed": 1}

        def wait(self, refs, num_returns, timeout):
            return [r for r in refs if r == "done"], []

    ex = RayExecutor.__new__(RayExecutor)
    ex.ray, ex.llm, ex._load = Ray(), None, {"actor": {"down", "done"}}
    sched = Scheduler(jobs, {}, workers=2)
    running = {
        ref: ("actor", Running(job, 0.0)) for ref, job in zip(("down", "done"), jobs, strict=True)
    }
    got = []
    with pytest.raises(EndpointOutageError, match="ep unreachable"):
        for g, result, error in ex._finished_or_drain("down", running, sched):
            got.append((g.seed, result, error))
    assert got == [(1, {"seed": 1}, None)] and not running


def test_a_ray_outage_beside_a_dead_actor_is_still_the_outage():
    """Draining after an outage meets an actor that died with two groups: both go back to
    the scheduler with the actor (its second ref raised KeyError, hiding the outage)."""
    from benchmarks.executors import Job, RayExecutor, Running, Scheduler

    groups = [Group("C0", (1.0, 0.5), "target_acquisition", s, ("nominal",)) for s in range(3)]
    jobs = [Job((g,)) for g in groups]

    class Ray:
        class exceptions:
            class RayActorError(Exception):
                pass

        def get(self, ref):
            if ref == "down":
                raise EndpointOutageError("ep unreachable")
            raise self.exceptions.RayActorError("actor died")

        def wait(self, refs, num_returns, timeout):
            return [r for r in refs if r != "down"], []

        def kill(self, actor):
            pass

    ex = RayExecutor.__new__(RayExecutor)
    ex.ray, ex.llm, ex._load = Ray(), None, {"a1": {"down"}, "a2": {"x1", "x2"}}
    ex._new_actor = lambda: None
    sched = Scheduler(jobs, {}, workers=2)
    running = {
        "down": ("a1", Running(jobs[0], 0.0)),
        "x1": ("a2", Running(jobs[1], 0.0)),
        "x2": ("a2", Running(jobs[2], 0.0)),
    }
    with pytest.raises(EndpointOutageError, match="ep unreachable"):
        list(ex._finished_or_drain("down", running, sched))
    assert not running and sum(sched.deaths.values()) == 2  # both to run again
