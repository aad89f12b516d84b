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

import pytest

from benchmarks import Store, run_sweep
from benchmarks.cli import main
from benchmarks.report import write_report
from benchmarks.work import RUN_FIELDS, experiment_view
from openai_proxy import OpenAIProxy
from supervisors.llm.endpoints import load_endpoints, resolve_endpoints
from supervisors.llm.local import local_server

SUITE = "custom:1/0.5:nominal"
HORIZON = 5.0  # one cycle per arm: five Optimizer calls or more per group


# the heavy modules one at a time (pytest -n 2 --dist loadgroup): two llama.cpp servers, or a
# server beside a Ray cluster, on two cores slow each other down several-fold
pytestmark = pytest.mark.xdist_group("heavy")


@pytest.fixture(scope="module")
def server():
    with local_server(slots=1, threads=1) as ep:  # one thread: no OpenMP spinning
        yield ep  # beside the other test worker


def _spec(url, model="smollm2-135m-instruct", **kw):
    return resolve_endpoints(base_url=url, model=model, environ={}, **kw)[0]


def _sweep(out, url, configs=("C2_v2",), **kw):
    kw.setdefault("workers", 1)
    return run_sweep(
        SUITE, configs=list(configs), out=out, endpoint=_spec(url), horizon_min=HORIZON, **kw
    )


def _experiment(rec: dict) -> dict:
    """A record without what measures the run (wall clocks, latencies, requests, retries)
    or names the server it went through."""
    out = {k: v for k, v in rec.items() if k not in (*RUN_FIELDS, "llm_s")}
    out["model"] = {k: v for k, v in rec["model"].items() if k != "base_url"}
    out["llm_cycles"] = [
        {k: v for k, v in c.items() if k not in ("latency_s", "wall_s")} for c in rec["llm_cycles"]
    ]
    return out


def load_endpoints_text(text: str):
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
        fh.write(text)
    return load_endpoints(fh.name)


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
        rc = main(
            [
                *("run", SUITE, "--configs", "C2_v2", "--workers", "1", "--no-progress"),
                *("--horizon-min", str(HORIZON), "--out", str(tmp_path / "flags")),
                *("--llm-base-url", proxy.base_url, "--llm-model", "smollm2-135m-instruct"),
            ]
        )
        assert rc == 0
        assert proxy.requests >= 5  # the flags reached the second server, not a new one
    monkeypatch.setenv("COLUMNA_LLM_BASE_URL", server.base_url)
    monkeypatch.setenv("COLUMNA_LLM_MODEL", "smollm2-135m-instruct")
    rc = main(
        [
            *("run", SUITE, "--configs", "C2_v2", "--workers", "1", "--no-progress"),
            *("--horizon-min", str(HORIZON), "--out", str(tmp_path / "env")),
        ]
    )
    assert rc == 0
    for name in ("flags", "env"):
        got = _by_id(tmp_path / name)
        assert got.keys() == base.keys()
        for cid, rec in got.items():
            assert rec["status"] == "done"
            assert _experiment(rec) == _experiment(base[cid])
    assert _by_id(tmp_path / "flags")[next(iter(base))]["model"]["base_url"] != server.base_url


def test_429_with_retry_after_is_waited_out_and_counted(server, baseline, tmp_path):
    _, base = baseline
    with OpenAIProxy(server.base_url) as proxy:  # the same path without faults (warm cache)
        clean = _sweep(tmp_path / "clean", proxy.base_url)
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
    assert 3.0 <= waited < 3.2
    for r in recs:
        # a retry changes nothing (the prices only add a cost)
        assert {**_experiment(r), "cost_usd": None} == _experiment(base[r["cell_id"]])

    # The cells' wall clocks less the model's own seconds: the sweep's wall clock also
    # counts starting a worker, and the model's compute varies by ±1 s on this machine.
    def off_model(rs):
        return sum(r["cell_wall_s"] - r["llm_s"] for r in rs)

    clean_recs = Store(tmp_path / "clean").records()
    print(
        f"wall: clean {clean.wall_s:.1f} s, with three 429s {res.wall_s:.1f} s; off the model: "
        f"{off_model(clean_recs):.2f} s vs {off_model(recs):.2f} s"
    )
    # the waits lie inside the cells' own time (not only in a counter); the difference of two
    # wall clocks is reported, not asserted: it moves by ±0.3 s with the other test worker
    assert off_model(recs) >= waited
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
    assert "## LLM usage per config and model" in md and "| 3 (3.0) |" in md
    data = json.loads((tmp_path / "s" / "report" / "report.json").read_text())
    assert data["llm"]["C2_v2"]["retries"] == 3


def test_one_limiter_bounds_requests_in_flight_across_workers(server, tmp_path):
    """Two workers run two LLM configs at once; the server sees at most the limit."""
    peaks = {}
    for limit in (1, 2):
        with OpenAIProxy(server.base_url) as proxy:
            res = run_sweep(
                SUITE,
                configs=["C2_v2", "C3_v2"],
                out=tmp_path / f"c{limit}",
                endpoint=_spec(proxy.base_url, max_concurrency=limit),
                horizon_min=HORIZON,
                workers=2,
            )
            assert res.failed_cells == 0
            peaks[limit] = proxy.max_in_flight
    assert peaks[1] == 1
    assert peaks[2] == 2  # the two workers did overlap: the bound of 1 was the limiter's


def test_record_then_replay_with_the_server_gone(server, tmp_path):
    with OpenAIProxy(server.base_url) as proxy:
        _sweep(tmp_path / "live", proxy.base_url, record=tmp_path / "tapes")
        url = proxy.base_url
    live = _by_id(tmp_path / "live")
    res = run_sweep(
        SUITE,
        configs=["C2_v2"],
        out=tmp_path / "again",
        replay=tmp_path / "tapes",
        horizon_min=HORIZON,
        workers=1,
    )
    assert res.failed_cells == 0
    again = _by_id(tmp_path / "again")
    assert again.keys() == live.keys()
    for cid, rec in again.items():
        assert rec["llm_requests"] == 0  # nothing was sent: the proxy's port is closed
        assert rec["iae"] == live[cid]["iae"]  # to the last bit
        assert experiment_view(rec) == experiment_view(live[cid])
        assert rec["model"]["base_url"] == url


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
            *("--llm-base-url", proxy.base_url, "--llm-model", "smollm2-135m-instruct"),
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


def test_embedded_default_runs_with_its_slots_in_the_manifest(tmp_path):
    res = run_sweep(
        SUITE, configs=["C2_v2"], out=tmp_path / "e", horizon_min=HORIZON, embedded_slots=1
    )
    recs = Store(tmp_path / "e").records()
    assert res.failed_cells == 0
    m = recs[0]["model"]
    assert m["rationale_max_chars"] == 60 and m["json_schema"] is True
    assert recs[0]["llm"] == "smollm2"
    assert all(r["prompt_tokens"] > 0 and r["completion_tokens"] > 0 for r in recs)
    assert all(r["cost_usd"] is None for r in recs)  # no prices: no made-up cost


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
    again = run_sweep(
        SUITE,
        configs=["C0", "C2_v2"],
        out=out,
        endpoint=_spec(server.base_url),
        horizon_min=HORIZON,
        retry_failed=True,
    )
    assert again.ran == ["C2_v2__F=1_zF=0.5__nominal__seed0"]  # C0 is not rerun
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
    rc = main(["doe-select", str(tmp_path / "doe"), "--name", "calibrated"])
    assert rc == 0
    sel = json.loads((tmp_path / "doe" / "doe_selection.json").read_text())
    assert len(sel["settings"]) == 4 and sel["chosen"]["id"].startswith("C2_v2~T=")
    entry = (tmp_path / "doe" / "pinned_endpoint.toml").read_text()
    table = load_endpoints_text(entry)["calibrated"]
    assert table.sampling().label == sel["chosen"]["sampling"]
    print("doe selection:", sel["chosen"], "fallback:", sel["fallback"])
