"""LLM sweeps against real OpenAI-compatible servers: the embedded llama.cpp server addressed
by URL, and a second server (a counting, fault-injecting proxy in front of it) that measures
what only a server sees — requests, requests in flight, requests per group."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from benchmarks import Store, run_sweep
from benchmarks.cli import main
from benchmarks.report import write_report
from benchmarks.work import RUN_FIELDS, experiment_view
from conftest import LLM, llm_spec
from openai_proxy import OpenAIProxy
from supervisors.llm.endpoints import load_endpoints

SUITE = "custom:1/0.5:nominal"
HORIZON = 5.0  # one cycle per arm: five Optimizer calls or more per group
MODEL = "smollm2-135m-instruct"

# every test here talks to the one embedded server of its test worker (conftest.llm_server)
pytestmark = list(LLM)


@pytest.fixture(scope="module")
def server(llm_server):
    return llm_server


_spec = llm_spec


def _sweep(out, url, configs=("C2_v2",), **kw):
    kw.setdefault("workers", 1)
    return run_sweep(
        SUITE, configs=list(configs), out=out, endpoint=_spec(url), horizon_min=HORIZON, **kw
    )


def _cli(*args, out, url=None):
    """``columna-bench run SUITE --configs C2_v2 ...`` in this process (its workers spawned)."""
    argv = ["run", SUITE, "--configs", "C2_v2", "--workers", "1", "--no-progress"]
    argv += ["--horizon-min", str(HORIZON), "--out", str(out), *args]
    if url is not None:
        argv += ["--llm-base-url", url, "--llm-model", MODEL]
    return main(argv)


def _experiment(rec: dict) -> dict:
    """A record without what measures the run (wall clocks, latencies, requests, retries)
    or names the server it went through."""
    out = {k: v for k, v in rec.items() if k not in (*RUN_FIELDS, "llm_s")}
    out["model"] = {k: v for k, v in rec["model"].items() if k != "base_url"}
    out["llm_cycles"] = [
        {k: v for k, v in c.items() if k not in ("latency_s", "wall_s")} for c in rec["llm_cycles"]
    ]
    return out


def _by_id(path):
    return {r["cell_id"]: r for r in Store(path).records()}


@pytest.fixture(scope="module")
def baseline(server, tmp_path_factory):
    """The library path straight to the embedded server, no faults."""
    out = tmp_path_factory.mktemp("base") / "s"
    res = _sweep(out, server.base_url)
    assert res.failed_cells == 0
    return res, _by_id(out)


def test_flags_and_env_vars_reach_another_server_with_the_library_records(
    server, baseline, tmp_path, monkeypatch
):
    _, base = baseline
    with OpenAIProxy(server.base_url) as proxy:
        assert _cli(out=tmp_path / "flags", url=proxy.base_url) == 0
        assert proxy.requests >= 5  # the flags reached the second server, not a new one
    monkeypatch.setenv("COLUMNA_LLM_BASE_URL", server.base_url)
    monkeypatch.setenv("COLUMNA_LLM_MODEL", MODEL)
    assert _cli(out=tmp_path / "env") == 0
    for name in ("flags", "env"):
        got = _by_id(tmp_path / name)
        assert got.keys() == base.keys()
        for cid, rec in got.items():
            assert rec["status"] == "done"
            assert _experiment(rec) == _experiment(base[cid])
    assert _by_id(tmp_path / "flags")[next(iter(base))]["model"]["base_url"] != server.base_url


def test_429_with_retry_after_is_waited_out_and_counted(server, baseline, tmp_path):
    _, base = baseline
    with OpenAIProxy(server.base_url, fail_first=3, retry_after="1") as proxy:
        spec = replace(_spec(proxy.base_url), price_prompt_per_1m=1.0, price_completion_per_1m=4.0)
        res = run_sweep(
            SUITE, configs=["C2_v2"], out=tmp_path / "s", endpoint=spec, horizon_min=HORIZON
        )
        assert proxy.faulted == 3
    recs = Store(tmp_path / "s").records()
    assert res.failed_cells == 0 and all(r["status"] == "done" for r in recs)
    assert sum(r["llm_retries"] for r in recs) == res.llm_retries == 3
    waited = sum(r["llm_wait_s"] for r in recs)  # measured: Retry-After 1 s, three times
    assert waited >= 3.0  # a lower bound only: a loaded machine sleeps longer, never shorter
    for r in recs:
        # a retry changes nothing (the prices only add a cost)
        assert {**_experiment(r), "cost_usd": None} == _experiment(base[r["cell_id"]])
    # the waits lie inside the cells' own time (not only in a counter): the cells' wall
    # clocks less the model's own seconds hold them
    assert sum(r["cell_wall_s"] - r["llm_s"] for r in recs) >= waited
    # the report sums them, and prices the tokens
    for r in recs:
        assert r["cost_usd"] == pytest.approx(
            (r["prompt_tokens"] * 1.0 + r["completion_tokens"] * 4.0) / 1e6
        )
    summary = write_report(tmp_path / "s")
    u = summary["llm"]["C2_v2"]
    assert (u["retries"], u["retry_wait_s"]) == (3, pytest.approx(waited))
    assert u["cost_usd_total"] == pytest.approx(sum(r["cost_usd"] for r in recs))
    md = (tmp_path / "s" / "report" / "report.md").read_text()
    assert "## LLM usage per config and model" in md and f"| 3 ({waited:.1f}) |" in md
    data = json.loads((tmp_path / "s" / "report" / "report.json").read_text())
    assert data["llm"]["C2_v2"]["retries"] == 3


def test_a_5xx_answer_is_retried_end_to_end_and_changes_nothing(server, baseline, tmp_path):
    """Two 503s (Retry-After 0) from the server: the sweep's retry policy resends, the cells
    finish with the retries counted and the records of a clean run."""
    _, base = baseline
    with OpenAIProxy(server.base_url, fail_first=2, status=503, retry_after="0") as proxy:
        res = _sweep(tmp_path / "s", proxy.base_url)
        assert proxy.faulted == 2 and proxy.requests >= 5 + 2
    recs = Store(tmp_path / "s").records()
    assert res.failed_cells == 0 and res.llm_retries == 2
    assert sum(r["llm_retries"] for r in recs) == 2
    for r in recs:
        assert r["status"] == "done" and _experiment(r) == _experiment(base[r["cell_id"]])


def test_one_limiter_bounds_requests_in_flight_across_workers(server, tmp_path):
    """Two workers run two LLM configs at once; the server sees at most the limit. Under a
    limit of 2 the proxy holds the first requests until 2 are in flight (a barrier: the
    workers do overlap, whatever the machine's speed); under a limit of 1 it holds the
    first request 10 s, a door open to a second one, which the limiter keeps out."""
    peaks = {}
    for limit in (1, 2):
        hold = {"hold_until": 2} if limit == 2 else {"hold_until": 2, "hold_timeout_s": 10.0}
        with OpenAIProxy(server.base_url, **hold) as proxy:
            res = run_sweep(
                SUITE,
                configs=["C2_v2", "C3_v2"],
                out=tmp_path / f"c{limit}",
                endpoint=_spec(proxy.base_url, max_concurrency=limit),
                horizon_min=HORIZON,
                workers=2,
            )
            assert res.failed_cells == 0
            assert proxy.peak_reached.is_set() == (limit == 2)
            peaks[limit] = proxy.max_in_flight
            groups = {g for g, n in proxy.by_group.items() if n}
        assert len(groups) == 2  # both groups sent requests through the one limiter
    assert peaks == {1: 1, 2: 2}


SECRET = "sk-columna-test-0123456789abcdef"


def _files_holding(root: Path, needle: bytes) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file() and needle in p.read_bytes()]


def test_record_then_replay_through_the_cli_with_the_server_gone_and_no_key_anywhere(
    server, tmp_path, monkeypatch, capfd
):
    """``--record`` through the CLI with a key from ``--llm-api-key-env``: the server gets the
    key; no record, transcript, log, manifest, trajectory or report holds it, nor the
    console. ``--replay`` then reruns with the server gone (a closed port): zero requests,
    the same records to the last bit."""
    monkeypatch.setenv("COLUMNA_TEST_SECRET_KEY", SECRET)
    tapes = tmp_path / "tapes"
    with OpenAIProxy(server.base_url) as proxy:
        rc = _cli(
            *("--llm-api-key-env", "COLUMNA_TEST_SECRET_KEY", "--record", str(tapes)),
            out=tmp_path / "live",
            url=proxy.base_url,
        )
        assert rc == 0
        url = proxy.base_url
        assert proxy.authorization == {f"Bearer {SECRET}"}  # the key was sent, every time
    live = _by_id(tmp_path / "live")
    assert len(live) == 5 and all(r["status"] == "done" for r in live.values())
    # one transcript per group (its five arms)
    assert [p.name for p in tapes.glob("*.jsonl")] == ["C2_v2__F=1_zF=0.5__nominal__seed0.jsonl"]
    assert _cli("--replay", str(tapes), out=tmp_path / "again") == 0
    again = _by_id(tmp_path / "again")
    assert again.keys() == live.keys()
    for cid, rec in again.items():
        assert rec["llm_requests"] == 0  # nothing was sent: the proxy's port is closed
        assert rec["iae"] == live[cid]["iae"]  # to the last bit
        assert experiment_view(rec) == experiment_view(live[cid])
        assert rec["model"]["base_url"] == url
    for d in ("live", "again"):
        assert main(["report", str(tmp_path / d)]) == 0
    (run,) = Store(tmp_path / "live").runs()
    assert run["endpoints"][0]["api_key_env"] == "COLUMNA_TEST_SECRET_KEY"  # its name only
    for root in ("live", "again", "tapes"):
        assert _files_holding(tmp_path / root, SECRET.encode()) == []
    assert len(list((tmp_path / "live").rglob("*"))) > 10  # records, trajectories, report
    out, err = capfd.readouterr()
    assert SECRET not in out and SECRET not in err


def test_replay_miss_is_a_named_error_in_the_cell(tmp_path, server):
    _sweep(tmp_path / "live", server.base_url, record=tmp_path / "tapes")
    for p in (tmp_path / "tapes").glob("*.jsonl"):
        p.write_text("")  # every transcript emptied
    res = run_sweep(
        SUITE, configs=["C2_v2"], out=tmp_path / "r", replay=tmp_path / "tapes", horizon_min=5.0
    )
    recs = Store(tmp_path / "r").records()
    assert res.failed_cells == 5
    assert all("CassetteMissError" in r["failure"] for r in recs)
    assert all(r["llm_requests"] == 0 for r in recs)


def test_sigkill_mid_llm_sweep_then_rerun_requeries_no_finished_group(server, tmp_path):
    suite = "custom:1/0.5,1.2/0.55,0.8/0.45:nominal,disturbance_rejection"
    out = tmp_path / "k"
    with OpenAIProxy(server.base_url) as proxy:
        cmd = [
            *(sys.executable, "-m", "benchmarks.cli", "run", suite, "--configs", "C2_v2"),
            *("--workers", "1", "--horizon-min", str(HORIZON), "--out", str(out)),
            *("--llm-base-url", proxy.base_url, "--llm-model", MODEL),
            "--no-progress",
        ]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not list((out / "groups").glob("*.json")):
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        finished = Store(out).done_ids()
        assert 0 < len(finished) < 3
        before = dict(proxy.by_group)
        res = run_sweep(
            suite,
            configs=["C2_v2"],
            out=out,
            endpoint=_spec(proxy.base_url),
            horizon_min=HORIZON,
            workers=1,
        )
        assert not set(res.ran) & finished
        for gid in finished:
            assert proxy.by_group[gid] == before[gid]  # not one request more
        assert all(proxy.by_group[g] > 0 for g in res.ran)
    ids = [r["cell_id"] for r in Store(out).records()]
    assert len(ids) == len(set(ids)) == 15


def test_embedded_default_runs_its_slots_from_the_cli(tmp_path):
    """No endpoint named: the sweep starts the embedded model itself, ``--llm-slots 2``
    server processes, each a replica of the one endpoint (two requests in flight)."""
    rc = main(
        [
            *("run", SUITE, "--configs", "C2_v2,C3_v2", "--workers", "2", "--llm-slots", "2"),
            *("--horizon-min", str(HORIZON), "--out", str(tmp_path / "e"), "--no-progress"),
        ]
    )
    assert rc == 0
    recs = Store(tmp_path / "e").records()
    assert len(recs) == 10 and all(r["status"] == "done" for r in recs)
    (run,) = Store(tmp_path / "e").runs()
    (ep,) = run["endpoints"]
    assert ep["max_concurrency"] == 2 and len({ep["base_url"], *ep["replicas"]}) == 2
    m = recs[0]["model"]
    assert m["rationale_max_chars"] == 60 and m["json_schema"] is True
    assert recs[0]["llm"] == "smollm2"
    assert all(r["prompt_tokens"] > 0 and r["completion_tokens"] > 0 for r in recs)
    assert all(r["cost_usd"] is None for r in recs)  # no prices: no made-up cost


def test_requests_per_min_from_the_cli_spaces_the_requests(server, tmp_path):
    """``--llm-requests-per-min 20``: one request per 3 s at most, however fast the model
    answers. A lower bound on the time the requests span (0.5 s allowed for a request's
    way from the limiter to the server)."""
    with OpenAIProxy(server.base_url) as proxy:
        rc = _cli("--llm-requests-per-min", "20", out=tmp_path / "r", url=proxy.base_url)
        assert rc == 0
        arrivals = list(proxy.arrivals)
    assert len(arrivals) >= 5
    assert arrivals[-1] - arrivals[0] >= 3.0 * (len(arrivals) - 1) - 0.5
    (run,) = Store(tmp_path / "r").runs()
    assert run["endpoints"][0]["requests_per_min"] == 20


def test_rate_limit_past_the_bound_fails_the_cell_and_retry_failed_reruns_only_it(
    server, baseline, tmp_path
):
    _, base = baseline
    out = tmp_path / "s"
    with OpenAIProxy(server.base_url, fail_first=10_000, retry_after="0") as proxy:
        res = run_sweep(
            SUITE,
            configs=["C0", "C2_v2"],
            out=out,
            endpoint=_spec(proxy.base_url),
            horizon_min=HORIZON,
        )
        assert proxy.requests == 5 * 6  # every arm: six attempts, then the cell fails
    recs = {r["cell_id"]: r for r in Store(out).records()}
    llm = [r for r in recs.values() if r["config"] == "C2_v2"]
    assert res.failed_cells == 5 and {r["failure_class"] for r in llm} == {"rate_limit"}
    assert all(r["llm_retries"] == 5 and r["llm_attempts_last"] == 6 for r in llm)
    done_c0 = {cid for cid, r in recs.items() if r["config"] == "C0"}
    assert all(recs[c]["status"] == "done" for c in done_c0)
    rc = main(
        [
            *("run", SUITE, "--configs", "C0,C2_v2", "--retry-failed", "--no-progress"),
            *("--horizon-min", str(HORIZON), "--out", str(out)),
            *("--llm-base-url", server.base_url, "--llm-model", MODEL),
        ]
    )
    assert rc == 0
    (_, again) = Store(out).runs()
    assert again["ran"] == 1  # only the failed group: C0 is not rerun
    for r in Store(out).records():
        assert r["status"] == "done"
        if r["config"] == "C2_v2":
            assert _experiment(r) == _experiment(base[r["cell_id"]])


def test_reduced_doe_runs_on_the_embedded_model_then_replays_and_selects(server, tmp_path):
    """2 temperatures × 2 top_p × reasoning off × 2 seeds, for real (llama.cpp honours T and
    top_p), recorded; replayed with no server; the selection rule picks from it."""
    suite = "doe:T=0,0.6_p=0.95,1_R=off"
    kw = {"configs": ["C2_v2"], "seeds": 2, "horizon_min": 10.0}
    res = run_sweep(
        suite, out=tmp_path / "doe", endpoint=_spec(server.base_url), record=tmp_path / "t", **kw
    )
    recs = Store(tmp_path / "doe").records()
    assert len(recs) == 8 and res.failed_cells == 0
    assert {r["model"]["sampling"] for r in recs} == {
        "T=0_p=0.95_R=off",
        "T=0_p=1_R=off",
        "T=0.6_p=0.95_R=off",
        "T=0.6_p=1_R=off",
    }
    assert all("T=" in r["cell_id"] and "_p=" in r["cell_id"] for r in recs)
    again = run_sweep(suite, out=tmp_path / "re", replay=tmp_path / "t", **kw)
    assert again.failed_cells == 0
    replayed = _by_id(tmp_path / "re")
    for r in recs:
        assert experiment_view(replayed[r["cell_id"]]) == experiment_view(r)
    pinned = tmp_path / "elsewhere" / "calibrated.toml"
    pinned.parent.mkdir()
    rc = main(["doe-select", str(tmp_path / "doe"), "--name", "calibrated", "--write", str(pinned)])
    assert rc == 0
    sel = json.loads((tmp_path / "doe" / "doe_selection.json").read_text())
    assert len(sel["settings"]) == 4 and sel["chosen"]["id"].startswith("C2_v2~T=")
    assert not (tmp_path / "doe" / "pinned_endpoint.toml").exists()  # --write: only there
    table = load_endpoints(pinned)["calibrated"]
    assert table.sampling().label == sel["chosen"]["sampling"]
    assert (table.base_url, table.model) == (server.base_url, MODEL)


def test_the_h3_configurations_show_the_last_three_cycles_and_c2_pid_runs_over_pi(server):
    """C2_v2_h3's Observer adds the last three cycles (targets and what followed) to the
    measurement line of C2_v2; C2_pid is the paper's v1 agent over the PI backend (on the
    tiny model v1 ends the first cycle at the Critic's limit, as C2 does)."""
    from benchmarks import run_cell
    from benchmarks.configs import get_config

    def observer_messages(config):
        """The first round's user message of each cycle, as the server received them."""
        with OpenAIProxy(server.base_url) as proxy:
            r = run_cell(
                config=config,
                scenario="F_step_+20pct",
                horizon_min=20.0,
                endpoint=_spec(proxy.base_url),
            )
        users = [b["messages"][-1]["content"] for b in proxy.bodies]
        return r, [u for u in users if "critic feedback" not in u]

    h3, with_past = observer_messages("C2_v2_h3")
    plain, without = observer_messages("C2_v2")
    assert h3.status == plain.status == "done"
    assert len(with_past) == len(without) == len(h3.llm_cycles) == 4
    for k, (a, b) in enumerate(zip(with_past, without, strict=True)):
        line, *rest = a.split("\nrecent cycles: ")
        assert "recent cycles" not in b
        assert line.startswith(f"cycle {k}, t = {5.0 * k:.1f} min")
        if k == 0:
            assert rest == [] and a == b  # nothing to show yet
            continue
        (past,) = rest
        shown = [p.split(":")[0] for p in past.split("; ")]
        assert shown == [f"cycle {j}" for j in range(max(0, k - 3), k)]
    assert get_config("C3_v2_h3").ungated_twin == "C2_v2_h3"
    cfg = get_config("C2_pid")
    assert cfg.env_kwargs()["backend"] == "pid" and cfg.llm["prompt"] == "v1"
    pid = run_cell(config="C2_pid", scenario="F_step_+20pct", endpoint=_spec(server.base_url))
    assert (pid.status, pid.failure_class) == ("failed", "critic_limit")
    (cycle,) = pid.llm_cycles
    assert cycle["rounds"] == 3 and cycle["verdicts"] == ["revise", "revise", "escalate"]
    assert cycle["target"] is None  # nothing accepted before: nothing to escalate to
