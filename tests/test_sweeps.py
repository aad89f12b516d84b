"""Sweeps: the same numbers as the env path, resumable after SIGKILL, Ray = local, bad input."""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import (
    Store,
    StoreVersionError,
    UnknownConfigError,
    UnknownSuiteError,
    run_cell,
    run_sweep,
    suite_groups,
)
from benchmarks.cli import main
from benchmarks.report import fmt, write_report
from benchmarks.work import classify_failure, experiment_view
from columna_gym.regulatory import mpc_preset
from columna_gym.scenarios import BASELINE_ARMS
from conftest import fixed_spec_iaes


def _scores(records, config):
    by = {r["scenario"]: r["score"] for r in records if r["config"] == config}
    return [by[a] for a in BASELINE_ARMS]


def test_nominal_sweep_reproduces_the_env_path_exactly(tmp_path):
    res = run_sweep("nominal", configs=["C0", "C1_x1"], out=tmp_path / "s", workers=2)
    assert len(res.ran) == 2 and res.failed_cells == 0
    recs = Store(tmp_path / "s").records()
    env_c0 = fixed_spec_iaes(backend="pid")
    env_c1 = fixed_spec_iaes(backend="mpc", mpc=mpc_preset("paper_c1_reused", multiplier=1))
    np.testing.assert_allclose(_scores(recs, "C0"), env_c0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(_scores(recs, "C1_x1"), env_c1, rtol=0, atol=1e-12)
    assert sum(_scores(recs, "C0")) == pytest.approx(0.836227, rel=5e-3)
    # rerunning skips everything
    again = run_sweep("nominal", configs=["C0", "C1_x1"], out=tmp_path / "s")
    assert again.ran == [] and len(again.skipped) == 2


def test_c0_off_nominal_grid_through_the_sweep(tmp_path):
    """SPEC §7.3 (c0_off_nominal_baseline.json): per-OP aggregates of the fixed TL gains at
    the natural start, 240 min; ∞ where the loops wind up and the column trips; 15 of 80
    cells infeasible, 13 of 16 OPs finite."""
    ref = {
        (0.8, 0.525): 4.231,
        (0.8, 0.55): 3.955,
        (0.9, 0.475): 3.195,
        (0.9, 0.525): 2.360,
        (0.9, 0.55): 1.675,
        (1.1, 0.45): 2.345,
        (1.1, 0.475): 2.425,
        (1.1, 0.525): 2.606,
        (1.1, 0.55): 2.643,
        (1.2, 0.45): 3.461,
        (1.2, 0.475): 3.541,
        (1.2, 0.525): 3.652,
        (1.2, 0.55): 3.676,
    }
    run_sweep("headline16", configs=["C0"], out=tmp_path / "c0", workers=2)
    recs = [r for r in Store(tmp_path / "c0").records() if r["submetric"] == "target_acquisition"]
    agg = {}
    for r in recs:
        agg[(r["F"], r["zF"])] = agg.get((r["F"], r["zF"]), 0.0) + r["score"]
    for op, v in ref.items():
        assert agg[op] == pytest.approx(v, rel=5e-3)
    assert sum(r["status"] != "done" for r in recs) == 15
    assert {r["failure_class"] for r in recs if r["status"] != "done"} == {"plant_trip"}
    assert sum(np.isfinite(v) for v in agg.values()) == 13
    # the headline: the reference analyzer's finite-only 1.183 over 13 of 16 OPs, and the
    # failure-aware figure in which the 3 infeasible OPs count: ∞ (SPEC §7.3's C0 row)
    summary = write_report(tmp_path / "c0")
    h = summary["headline"]["C0"]["target_acquisition"]
    assert h["p95"] == pytest.approx(1.183, abs=5e-4) and (h["ops_finite"], h["ops"]) == (13, 16)
    assert h["p95_failure_aware"] == float("inf")
    assert "C0" not in summary["outcome"]  # a baseline is not judged
    md = (tmp_path / "c0" / "report" / "report.md").read_text()
    data = json.loads((tmp_path / "c0" / "report" / "report.json").read_text())
    jh = data["headline"]["C0"]["target_acquisition"]
    assert f"| C0 | pid | target acquisition | {fmt(jh['p95'])} | 13/16 | ∞ |" in md
    assert jh["p95_failure_aware"] == "inf"


@pytest.mark.integration
def test_sigkill_then_resume_runs_every_cell_exactly_once(tmp_path):
    out = tmp_path / "k"
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.cli",
        "run",
        "headline16",
        "--configs",
        "C0",
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-batch",  # the worker pool's kill and resume (a batch commits when it ends)
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "groups").glob("*.json"))) < 3:
        time.sleep(0.05)
    time.sleep(np.random.default_rng(27).uniform(0.0, 0.5))  # mid-commit, seeded
    os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its workers, mid-sweep
    proc.wait()
    before = Store(out).done_ids()
    assert 0 < len(before) < 32
    res = run_sweep("headline16", configs=["C0"], out=out, workers=2, batched=False)
    assert not set(res.ran) & before  # no finished group recomputed
    assert set(res.ran) | before == {g.id for g in suite_groups("headline16", ["C0"])}
    recs = Store(out).records()
    ids = [r["cell_id"] for r in recs]
    assert len(ids) == len(set(ids)) == 160


@pytest.mark.integration
@pytest.mark.parametrize(
    ("sig", "code", "named"),
    [(signal.SIGTERM, 128 + signal.SIGTERM, "SIGTERM"), (signal.SIGINT, 130, "KeyboardInterrupt")],
)
def test_a_signal_stops_the_sweep_cleanly_and_logs_an_interrupted_run(tmp_path, sig, code, named):
    out = tmp_path / "t"
    cmd = [sys.executable, "-m", "benchmarks.cli", "run", "headline16", "--configs", "C0"]
    cmd += ["--out", str(out), "--workers", "2", "--no-batch", "--no-progress"]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # an xdist worker ignores SIGINT, and an ignored SIGINT is inherited (a shell's
        # background job too): the CLI then rightly keeps it ignored; a terminal's is default
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "groups").glob("*.json"))) < 2:
        time.sleep(0.05)
    proc.send_signal(sig)  # the CLI alone: it must stop its own workers
    assert proc.wait(timeout=30) == code
    store = Store(out)
    (run,) = store.runs()
    assert run["interrupted"] == named
    assert run["ran"] == len(store.done_ids()) < 32
    assert run["wall_s"] > 0
    if sig == signal.SIGINT:
        return  # the resume below is the same for either signal
    res = run_sweep("headline16", configs=["C0"], out=out, workers=2, batched=False)
    assert len(res.ran) + run["ran"] == 32
    runs = Store(out).runs()
    assert len(runs) == 2 and "interrupted" not in runs[1]
    write_report(out)
    md = (out / "report" / "report.md").read_text()
    assert "over 2 logged run(s), 1 interrupted (SIGTERM)" in md


def _ray_needs_token() -> bool:
    import ray

    major, minor = (int(v) for v in ray.__version__.split(".")[:2])
    return (major, minor) >= (2, 52)  # token auth exists from 2.52 (default on from 2.61)


PAUSE_SUP = """
import time
import numpy as np

class Pause:
    \"\"\"The spec, after a pause per cycle: a group whose length is its sleeps.\"\"\"
    def reset(self, *, seed=None, info=None):
        pass
    def act(self, obs, info):
        time.sleep(0.4)
        return np.array([0.99, 0.01], np.float32)
"""


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A Ray cluster started as a separate process, as a user would (ray start --head), 2
    CPUs; this process its driver, with a directory of test supervisors on the workers'
    path (``import:pause_sup:Pause``)."""
    import socket

    import ray

    mods = tmp_path_factory.mktemp("raymods")
    (mods / "pause_sup.py").write_text(PAUSE_SUP)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    ray_bin = str(Path(sys.executable).parent / "ray")
    # Ray >= 2.61 authenticates every cluster by default: a token in ~/.ray/auth_token (made
    # once, if missing), which the head and this process's client both read
    if _ray_needs_token():
        subprocess.run(
            [ray_bin, "get-auth-token", "--generate"], check=True, stdout=subprocess.DEVNULL
        )
    # its own temporary directory: at the end, exactly the processes of this cluster are
    # stopped (``ray stop`` would stop every Ray cluster of the machine)
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths are long
    subprocess.run(
        [
            *(ray_bin, "start", "--head", f"--port={port}", "--num-cpus=2", f"--temp-dir={temp}"),
            *("--include-dashboard=false", "--disable-usage-stats"),
        ],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    src = str(Path(__file__).resolve().parents[1] / "src")
    path = os.pathsep.join([str(mods), src])
    ray.init(
        address=f"127.0.0.1:{port}",
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": path}},
    )
    sys.path.insert(0, str(mods))  # the driver resolves the name too
    try:
        yield f"127.0.0.1:{port}"
    finally:
        sys.path.remove(str(mods))
        ray.shutdown()
        _stop_processes_under(temp)
        shutil.rmtree(temp, ignore_errors=True)


def _stop_processes_under(temp: str) -> None:
    """SIGTERM, then SIGKILL after 10 s, every process whose command line names ``temp``."""

    def pids() -> list[int]:
        out = []
        for d in Path("/proc").iterdir():
            if d.name.isdigit() and int(d.name) != os.getpid():
                try:
                    if temp.encode() in (d / "cmdline").read_bytes():
                        out.append(int(d.name))
                except OSError:
                    pass
        return out

    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + 10
        while pids() and time.monotonic() < deadline:
            time.sleep(0.1)


RAY = (pytest.mark.integration, pytest.mark.xdist_group("ray"))


@RAY[0]
@RAY[1]
def test_ray_cluster_times_groups_from_their_start_and_matches_the_local_pool(
    tmp_path, ray_cluster
):
    """Ten groups of ≥ 4 s each (their supervisor pauses 0.4 s per cycle, 10 cycles) queue
    on 2 CPUs: the last ones start ≥ 16 s after submission. A 14-s limit per group, counted
    from each group's start, times none out (a group takes 4 s and its simulation); counted
    from submission, it would time out the queued ones."""
    ops = "0.9/0.45,1.2/0.55,0.8/0.45,1.2/0.45,0.8/0.55,1.1/0.5,0.9/0.5,1/0.55,1/0.45,1.1/0.45"
    res = run_sweep(
        f"custom:{ops}:disturbance_rejection",
        configs=["import:pause_sup:Pause"],
        out=tmp_path / "h",
        executor="ray",
        address=ray_cluster,
        timeout_s=14.0,
        horizon_min=10.0,
    )
    recs = Store(tmp_path / "h").records()
    assert len(recs) == 50 and len(res.ran) == 10
    assert res.wall_s >= 5 * 4.0  # the queue: five rounds of two groups, 4 s of pauses each
    assert [r["failure_class"] for r in recs if r["status"] != "done"] == []
    local = run_sweep("nominal", configs=["C0"], out=tmp_path / "l", workers=1)
    remote = run_sweep(
        "nominal", configs=["C0"], out=tmp_path / "r", executor="ray", address=ray_cluster
    )
    assert local.failed_cells == remote.failed_cells == 0
    a, b = Store(tmp_path / "l").records(), Store(tmp_path / "r").records()
    key = lambda r: r["cell_id"]  # noqa: E731
    for ra, rb in zip(sorted(a, key=key), sorted(b, key=key), strict=True):
        assert ra["cell_id"] == rb["cell_id"] and ra["score"] == rb["score"]
        assert ra["steps"] == rb["steps"]


@RAY[0]
@RAY[1]
def test_ray_limiter_bounds_holders_across_tasks_and_returns_a_killed_owners_slots(
    ray_cluster,
):
    """Six tasks take a slot five times each and hold it until the expected peak is in
    flight (a barrier in an actor: min(2, tasks still running) holders); the peak, measured
    by the actor, reaches 2 and never exceeds it."""
    import threading

    import ray

    from supervisors.llm.limits import RayLimiter

    lim = RayLimiter(max_concurrency=2)

    @ray.remote(num_cpus=0, max_concurrency=16)
    class Meter:
        def __init__(self, limit, alive):
            self.n = self.peak = 0
            self.limit, self.alive = limit, alive
            self.cond = threading.Condition()

        def enter(self):
            with self.cond:
                self.n += 1
                self.peak = max(self.peak, self.n)
                self.cond.notify_all()
                self.cond.wait_for(lambda: self.n >= min(self.limit, self.alive), timeout=120)

        def leave(self):
            with self.cond:
                self.n -= 1

        def finished(self):
            with self.cond:
                self.alive -= 1
                self.cond.notify_all()

        def seen(self):
            return self.peak

    meter = Meter.remote(2, 6)

    @ray.remote(num_cpus=0)
    def hold(lim, meter, n):
        for _ in range(n):
            i = lim.acquire("task")
            ray.get(meter.enter.remote())
            ray.get(meter.leave.remote())
            lim.release(i)
        ray.get(meter.finished.remote())
        return True

    assert all(ray.get([hold.remote(lim, meter, 5) for _ in range(6)]))
    assert ray.get(meter.seen.remote()) == 2 == lim.peak()  # reached, never exceeded
    a, b = lim.acquire("killed-group"), lim.acquire("killed-group")
    assert {a, b} == {0, 1}
    lim.release_owner("killed-group")  # the driver's clean-up after a group timeout
    c = lim.acquire("next")
    assert c in (0, 1)
    lim.release(c)


@RAY[0]
@RAY[1]
def test_the_ray_limiter_bounds_an_llm_sweep_on_the_cluster(ray_cluster, llm_server, tmp_path):
    """Two LLM groups on the Ray cluster through an endpoint of one request in flight (the
    sweep's RayLimiter): the proxy holds the first request 10 s, a door open to a second
    one at once, which the limiter keeps out; then the same records as the local pool."""
    from conftest import llm_spec
    from openai_proxy import OpenAIProxy

    suite, kw = "custom:1/0.5:nominal", {"configs": ["C2_v2", "C3_v2"], "horizon_min": 5.0}
    with OpenAIProxy(llm_server.base_url, hold_until=2, hold_timeout_s=10.0) as proxy:
        res = run_sweep(
            suite,
            out=tmp_path / "ray",
            executor="ray",
            address=ray_cluster,
            endpoint=llm_spec(proxy.base_url, max_concurrency=1),
            **kw,
        )
        assert res.failed_cells == 0
        assert proxy.held_out.is_set() and proxy.max_in_flight == 1
        assert len({g for g, n in proxy.by_group.items() if n}) == 2
    local = run_sweep(
        suite, out=tmp_path / "local", workers=1, endpoint=llm_spec(llm_server.base_url), **kw
    )
    assert local.failed_cells == 0
    a = {r["cell_id"]: experiment_view(r) for r in Store(tmp_path / "ray").records()}
    b = {r["cell_id"]: experiment_view(r) for r in Store(tmp_path / "local").records()}
    assert a.keys() == b.keys() and len(a) == 10
    for cid in a:
        assert a[cid]["iae"] == b[cid]["iae"], cid  # greedy decoding: the same replies


@pytest.mark.integration
def test_local_pool_kills_a_group_that_overruns_and_goes_on(tmp_path, monkeypatch, capsys):
    """``--group-timeout 30`` through the CLI: a supervisor that never answers is killed at
    the limit; the C0 groups beside it (well under a second each) finish; the exit code says
    cells are left for ``--retry-failed`` (SPEC §10: 0 only when every cell is done)."""
    from benchmarks.cli import EXIT_RETRYABLE

    (tmp_path / "slowsup.py").write_text(
        "import threading\nimport numpy as np\n"
        "class Sleepy:\n"
        "    def reset(self, *, seed=None, info=None):\n"
        "        pass\n"
        "    def act(self, obs, info):\n"
        "        threading.Event().wait()  # forever: only the time limit ends it\n"
        "        return np.array([0.99, 0.01], np.float32)\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    rc = main(
        [
            *("run", "nominal", "--configs", "import:slowsup:Sleepy,C0", "--workers", "2"),
            *("--group-timeout", "30", "--out", str(tmp_path / "t"), "--no-progress"),
        ]
    )
    assert rc == EXIT_RETRYABLE == 3
    assert "5 cells of this plan failed on infrastructure" in capsys.readouterr().out
    recs = Store(tmp_path / "t").records()
    slow = [r for r in recs if r["config"].startswith("import:")]
    assert {r["failure_class"] for r in slow} == {"timeout"} and len(slow) == 5
    assert all(r["failure"].startswith("timeout: group exceeded 30 s") for r in slow)
    assert all(r["status"] == "done" for r in recs if r["config"] == "C0")
    assert sum(r["status"] != "done" for r in recs) == 5


def test_first_seed_and_conditions_from_the_cli_are_the_library_s(tmp_path):
    """``--seeds 2 --first-seed 3 --conditions analyzer``: seeds 3 and 4 under the analyzers,
    the records of the same sweep through the library."""
    suite = "custom:1.2/0.55:disturbance_rejection"
    rc = main(
        [
            *("run", suite, "--configs", "A_random", "--seeds", "2", "--first-seed", "3"),
            *("--conditions", "analyzer", "--horizon-min", "10", "--workers", "1"),
            *("--out", str(tmp_path / "cli"), "--no-progress"),
        ]
    )
    assert rc == 0
    run_sweep(
        suite,
        configs=["A_random"],
        seeds=2,
        first_seed=3,
        conditions=("analyzer",),
        horizon_min=10.0,
        out=tmp_path / "lib",
        workers=1,
    )
    cli = {r["cell_id"]: r for r in Store(tmp_path / "cli").records()}
    lib = {r["cell_id"]: r for r in Store(tmp_path / "lib").records()}
    assert cli.keys() == lib.keys() and len(cli) == 10
    assert {r["seed"] for r in cli.values()} == {3, 4}
    assert {r["condition"] for r in cli.values()} == {"analyzer"}
    for cid, r in cli.items():
        assert experiment_view(r) == experiment_view(lib[cid])
    by_seed = {s: sorted(r["score"] for r in cli.values() if r["seed"] == s) for s in (3, 4)}
    assert by_seed[3] != by_seed[4]  # the seeds are the random archetype's draws


def test_report_writes_tables_json_and_figures(tmp_path):
    run_sweep("nominal", configs=["C0", "C1_x1"], out=tmp_path / "s", workers=2)
    summary = write_report(tmp_path / "s")
    rep = tmp_path / "s" / "report"
    text = (rep / "report.md").read_text()
    assert "## IAE per arm, nominal" in text and "| C0 | 0.3312 |" in text
    data = json.loads((rep / "report.json").read_text())
    assert data["per_scenario"]["nominal"]["C0"]["F_step_+20pct"]["median"] == pytest.approx(
        0.331154, rel=5e-3
    )
    assert {"per_scenario_iae.png", "dashboard.png"} <= set(summary["figures"])
    for name in summary["figures"]:
        assert (rep / name).stat().st_size > 5000
    assert (rep / "cells.parquet").exists()


def test_bad_input_lists_valid_names(tmp_path):
    with pytest.raises(UnknownSuiteError, match="headline16"):
        suite_groups("everything", ["C0"])
    with pytest.raises(UnknownSuiteError, match="F/zF"):
        suite_groups("custom:1.2-0.55", ["C0"])
    groups = suite_groups("custom:1.2/0.55,1/0.5:target_acquisition,nominal", ["C0"])
    assert [g.id for g in groups] == [
        "C0__F=1.2_zF=0.55__target_acquisition__seed0",
        "C0__F=1_zF=0.5__nominal__seed0",
    ]
    with pytest.raises(UnknownConfigError, match="C1_agent_backend"):
        suite_groups("nominal", ["C9"])
    with pytest.raises(ValueError, match="F_step_\\+20pct"):
        run_cell(config="C0", scenario="F_step_+99pct")
    from columna_gym import InvalidInputError

    with pytest.raises(InvalidInputError, match=r"^op:"):
        run_cell(config="C0", op=(0.8, 1.5), scenario="hold", submetric="target_acquisition")
    ok = run_cell(config="C0", scenario="F_step_+20pct")
    assert ok.status == "done" and ok.score == pytest.approx(0.331154, rel=5e-3)


def test_a_sweep_plan_is_checked_before_anything_runs_and_each_group_runs_once(tmp_path):
    from benchmarks.cells import SweepSettingsError

    # a configuration twice, or under two names of one gate: one group each
    groups = suite_groups("nominal", ["C0", "C0", "C0+gate", "C0+gate:paper"])
    assert [g.config for g in groups] == ["C0", "C0+gate"]
    import numpy as np

    assert len(suite_groups("nominal", ["A_noisy"], np.int64(2), first_seed=np.int64(1))) == 2
    for kw, match in [
        ({"seeds": 0}, "seeds=0"),
        ({"first_seed": -1}, "first_seed=-1"),
        ({"horizon_min": float("nan")}, "horizon_min=nan"),
        ({"horizon_min": 7.0}, "horizon_min=7.0"),
    ]:
        with pytest.raises(SweepSettingsError, match=match):
            suite_groups("nominal", ["C0"], **kw)
    for suite, match in [
        ("custom:1.2/0.55:foo", "unknown sub-metric"),
        ("custom:-1/0.5", "F > 0"),
        ("custom:nan/0.5", "F > 0"),
    ]:
        with pytest.raises(UnknownSuiteError, match=match):
            suite_groups(suite, ["C0"])
    with pytest.raises(SweepSettingsError, match="no group"):  # nominal only at (1, 0.5)
        suite_groups("custom:1.2/0.55:nominal", ["C0"])
    with pytest.raises(SweepSettingsError, match="share the id"):  # they print alike
        suite_groups("custom:1.2/0.55,1.2000001/0.55:target_acquisition", ["C0"])
    # an oracle's forks replay the analyzers' future noise: off the exact column it foresees
    with pytest.raises(SweepSettingsError, match="exact column only"):
        suite_groups("nominal", ["ORACLE"], conditions=("analyzer",))
    # config RL has a policy per training seed (0-2): seed 3 failed every cell at run time
    assert len(suite_groups("nominal", ["RL", "RL+gate"], 3)) == 6
    with pytest.raises(SweepSettingsError, match=r"RL runs seeds \[0, 1, 2\] only"):
        suite_groups("nominal", ["RL"], 2, first_seed=2)
    with pytest.raises(ValueError, match="workers=-1"):  # it waited forever for no worker
        run_sweep("nominal", configs=["C0"], out=tmp_path / "w", workers=-1)
    assert not (tmp_path / "w").exists()


def test_a_path_that_cannot_be_made_is_one_line_not_a_traceback(tmp_path, capsys):
    run_sweep("custom:1.2/0.55:disturbance_rejection", configs=["C0"], out=tmp_path / "s")
    (tmp_path / "afile").write_text("")  # a file where the report's directory would go
    assert main(["report", str(tmp_path / "s"), "--out", str(tmp_path / "afile")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("columna-bench: error: FileExistsError")


def test_a_sweep_resumed_on_another_model_is_refused(tmp_path):
    """Two recordings of one endpoint name, different models (no transcript: every LLM cell
    fails, the sweep still runs): the second may not resume the first's store."""
    from benchmarks.llm import _write_endpoints
    from benchmarks.store import StoreVersionError
    from supervisors.llm.endpoints import EndpointSpec

    for d, model in (("a", "model-one"), ("b", "model-two")):
        (tmp_path / d).mkdir()
        spec = EndpointSpec(name="e", base_url="http://127.0.0.1:9/v1", model=model)
        _write_endpoints(tmp_path / d, [spec])
    out = tmp_path / "s"
    run_sweep("nominal", configs=["C2"], out=out, replay=tmp_path / "a", workers=1)
    assert Store(out).manifest()["sweep"]["models"]["e"][0] == "model-one"
    again = run_sweep("nominal", configs=["C2"], out=out, replay=tmp_path / "a", workers=1)
    assert again.skipped and not again.ran  # the same model resumes (nothing left to run)
    with pytest.raises(StoreVersionError, match="another sweep"):
        run_sweep("nominal", configs=["C2"], out=out, replay=tmp_path / "b", workers=1)


def test_a_dry_run_of_a_replay_lists_the_groups_of_its_recorded_endpoints(tmp_path, capsys):
    from benchmarks.llm import _write_endpoints
    from supervisors.llm.endpoints import EndpointSpec

    url = "http://127.0.0.1:9/v1"
    _write_endpoints(tmp_path, [EndpointSpec(name=n, base_url=url, model="m") for n in "ab"])
    args = ["run", "nominal", "--configs", "C2", "--replay", str(tmp_path), "--dry-run"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "10 cells in 2 groups" in out and "C2@a__" in out and "C2@b__" in out


def test_incompatible_store_is_refused_and_untouched(tmp_path):
    out = tmp_path / "s"
    run_sweep("nominal", configs=["C0"], out=out, workers=1)
    man = (out / "manifest.json").read_text()
    with pytest.raises(StoreVersionError, match="another sweep"):
        run_sweep("nominal", configs=["C1"], out=out)
    data = json.loads(man)
    data["schema_version"] = 999
    (out / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(StoreVersionError, match="schema"):
        run_sweep("nominal", configs=["C0"], out=out)
    assert json.loads((out / "manifest.json").read_text())["schema_version"] == 999


def test_failure_classes_come_from_types():
    import httpx

    from columna_gym.operating_points import InfeasibleSubmetricError
    from supervisors.llm import errors as e

    cases = [
        (e.LLMRateLimitError("x", status=429, body=""), "rate_limit"),
        (e.LLMServerError("x", status=503, body="429 inside the body"), "server_5xx"),
        (e.LLMTimeoutError("read timed out"), "timeout"),
        (e.LLMResponseParseError("no JSON"), "llm_parse"),
        (e.LLMResponseFormatError("null content"), "llm_parse"),
        (e.CriticLoopLimitError("budget"), "critic_limit"),
        (InfeasibleSubmetricError("no pre-stage"), "pre_stage_infeasible"),
        (RuntimeError("rate limit 429 timeout"), "error"),  # text never decides
        (httpx.ConnectError("x"), "error"),
    ]
    for exc, klass in cases:
        assert classify_failure(exc) == klass


def test_paired_order_runs_matched_cells_first():
    """A sweep stopped early has run the same cells under every condition and config: seed
    by seed, one (OP, sub-metric) block at a time; the set of groups is unchanged."""
    from benchmarks.cells import paired_order

    groups = suite_groups(
        "screening", ["C0", "C1_agent_backend"], 2, conditions=("exact", "analyzer")
    )
    ordered = paired_order(groups)
    assert sorted(g.id for g in ordered) == sorted(g.id for g in groups)
    assert [g.seed for g in ordered] == sorted(g.seed for g in ordered)
    first = ordered[:4]  # the first block: one OP and sub-metric, both conditions, both configs
    assert len({(g.op, g.submetric) for g in first}) == 1
    assert {(g.config, g.condition) for g in first} == {
        (c, k) for c in ("C0", "C1_agent_backend") for k in ("exact", "analyzer")
    }


def test_a_store_resumes_under_any_spelling_of_its_plan(tmp_path):
    """Another order, a name twice, the gate's other name, the suite's own conditions: the
    same groups, so the same store (each was refused as 'another sweep')."""
    from benchmarks.store import StoreVersionError

    out = tmp_path / "s"
    first = run_sweep("nominal", configs=["C0+gate", "C0"], out=out, horizon_min=10, workers=1)
    assert len(first.ran) == 2
    again = run_sweep(
        "nominal",
        configs=["C0", "C0+gate:paper", "C0"],
        conditions=("exact",),
        out=out,
        horizon_min=10,
        workers=1,
    )
    assert again.ran == [] and sorted(again.skipped) == sorted(first.ran)
    with pytest.raises(StoreVersionError, match="another sweep"):  # another plan still is
        run_sweep("nominal", configs=["C0"], out=out, horizon_min=10, workers=1)


def test_a_configuration_whose_settings_changed_under_its_name_does_not_resume(tmp_path, registry):
    """``+gate:noise`` was z = 3 and is 1.5: resumed under the name, a store of the old
    cells would have mixed the two settings. A configuration registered again with other
    settings is refused by name; the same settings resume; a store written before settings
    were recorded resumes as it was written."""
    from dataclasses import replace

    from benchmarks import get_config, register_config

    mine = register_config(replace(get_config("C1"), name="mine"))
    kw = {"configs": ["mine"], "out": tmp_path / "s", "horizon_min": 10, "workers": 1}
    first = run_sweep("nominal", **kw)
    man = Store(kw["out"]).manifest()
    assert man["sweep"]["settings"] == {"mine": mine.settings_digest}
    assert sorted(run_sweep("nominal", **kw).skipped) == sorted(first.ran)  # resumed
    other = replace(mine, mpc_multiplier=2.0)
    assert other.settings_digest != mine.settings_digest
    labels = {"role": "supervisor", "batchable": not mine.batchable, "ungated_twin": "x"}
    assert mine.role != "supervisor"  # each label changed, the digest not
    relabelled = replace(mine, same_backend_reference="y", **labels)
    assert relabelled.settings_digest == mine.settings_digest
    register_config(other, replace=True)
    with pytest.raises(StoreVersionError, match="cells of mine under other settings"):
        run_sweep("nominal", **kw)
    del man["sweep"]["settings"]  # a store of an earlier version
    (kw["out"] / "manifest.json").write_text(json.dumps(man))
    register_config(mine, replace=True)
    assert sorted(run_sweep("nominal", **kw).skipped) == sorted(first.ran)


def test_bad_command_lines_are_refused_in_one_line_before_anything_runs(
    tmp_path, capsys, monkeypatch
):
    """A dry run checks what the run would (--workers -1 passed it); ',' names no config
    (it ran the suite's default); --llm-groups 0 without an LLM config; an unreachable Ray
    address (Ray retried it for minutes); perf's own entry point reads its flags."""
    from benchmarks import perf
    from benchmarks.executors import _reachable

    for extra, what in [
        (["--configs", "C0", "--workers", "-1", "--dry-run"], "workers=-1"),
        (["--configs", ",", "--dry-run"], "names no configuration"),
        (["--configs", "C0", "--llm-groups", "0", "--dry-run"], "llm_groups=0"),
    ]:
        assert main(["run", "nominal", *extra]) == 2
        assert what in capsys.readouterr().err
    with pytest.raises(ConnectionError, match=r"no Ray cluster answers at 127\.0\.0\.1:1"):
        _reachable("127.0.0.1:1")  # port 1: nothing listens
    import sys

    monkeypatch.setattr(sys, "argv", ["python -m benchmarks.perf", "--bogus-flag"])
    with pytest.raises(SystemExit):
        perf.main()  # the command line's flags: it parsed none and ran every case
