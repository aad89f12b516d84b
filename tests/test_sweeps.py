"""Sweeps: the same numbers as the env path, resumable after SIGKILL, Ray = local, bad input."""

import json
import os
import signal
import subprocess
import sys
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
from benchmarks.report import fmt, write_report
from benchmarks.work import classify_failure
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
    time.sleep(np.random.default_rng().uniform(0.0, 0.5))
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


@pytest.fixture(scope="module")
def ray_cluster():
    """A Ray cluster started as a separate process, as a user would (ray start --head)."""
    import socket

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
    subprocess.run(
        [
            *(ray_bin, "start", "--head", f"--port={port}", "--num-cpus=2"),
            *("--include-dashboard=false", "--disable-usage-stats"),
        ],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        ray.shutdown()
        subprocess.run([ray_bin, "stop", "--force"], stdout=subprocess.DEVNULL)


@pytest.mark.xdist_group("heavy")  # not beside the llama.cpp servers
def test_ray_cluster_times_groups_from_their_start_and_matches_the_local_pool(
    tmp_path, ray_cluster
):
    """headline16 C0 on a 2-CPU cluster with an 8-s limit per group: each group takes under
    a second, but 32 groups queue on 2 CPUs; a limit counted from submission timed out 105
    of 160 cells. Counted from the start of each group: none."""
    res = run_sweep(
        "headline16",
        configs=["C0"],
        out=tmp_path / "h",
        executor="ray",
        address=ray_cluster,
        timeout_s=8.0,
    )
    recs = Store(tmp_path / "h").records()
    assert len(recs) == 160
    assert not [r for r in recs if r["failure_class"] == "timeout"]
    assert sum(r["status"] != "done" for r in recs) == res.failed_cells == 15  # the C0 trips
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


@pytest.mark.xdist_group("heavy")  # not beside the llama.cpp servers
def test_ray_limiter_bounds_holders_across_tasks_and_returns_a_killed_owners_slots(
    ray_cluster,
):
    import ray

    from supervisors.llm.limits import RayLimiter

    if not ray.is_initialized():
        ray.init(address=ray_cluster, log_to_driver=False)
    lim = RayLimiter(max_concurrency=2)

    @ray.remote(num_cpus=0)
    def hold(lim, n):
        for _ in range(n):
            i = lim.acquire("task")
            time.sleep(0.02)
            lim.release(i)
        return True

    assert all(ray.get([hold.remote(lim, 5) for _ in range(6)]))
    assert lim.peak() == 2  # six tasks, never more than two slots held
    a, b = lim.acquire("killed-group"), lim.acquire("killed-group")
    assert {a, b} == {0, 1}
    lim.release_owner("killed-group")  # the driver's clean-up after a group timeout
    c = lim.acquire("next")
    assert c in (0, 1)
    lim.release(c)


def test_local_pool_kills_a_group_that_overruns_and_goes_on(tmp_path):
    (tmp_path / "slowsup.py").write_text(
        "import time\nimport numpy as np\n"
        "class Sleepy:\n"
        "    def reset(self, *, seed=None, info=None):\n"
        "        pass\n"
        "    def act(self, obs, info):\n"
        "        time.sleep(60)\n"
        "        return np.array([0.99, 0.01], np.float32)\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        res = run_sweep(
            "nominal",
            configs=["import:slowsup:Sleepy", "C0"],
            out=tmp_path / "t",
            workers=2,
            timeout_s=3.0,
        )
    finally:
        sys.path.remove(str(tmp_path))
    recs = Store(tmp_path / "t").records()
    slow = [r for r in recs if r["config"].startswith("import:")]
    assert {r["failure_class"] for r in slow} == {"timeout"} and len(slow) == 5
    assert all(r["status"] == "done" for r in recs if r["config"] == "C0")
    assert res.failed_cells == 5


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
