"""Endpoint selection, bad input before any cell runs, the retry policy (MockTransport error
paths) and the limiter shared across processes."""

import json
import multiprocessing as mp
import time
from dataclasses import replace
from datetime import UTC, datetime

import httpx
import pytest

from benchmarks import UnknownConfigError, get_config
from benchmarks.cli import main
from supervisors.llm import ChatClient, LLMRateLimitError, LLMServerError
from supervisors.llm.client import RetryPolicy, retry_after_s
from supervisors.llm.endpoints import EndpointSpec, load_endpoints, resolve_endpoints
from supervisors.llm.errors import (
    EndpointConfigError,
    MissingAPIKeyError,
    UnknownEndpointError,
    UnknownReasoningProtocolError,
)
from supervisors.llm.limits import FileLimiter

MSGS = [{"role": "system", "content": "s"}, {"role": "user", "content": "u"}]
OK = {
    "model": "m",
    "choices": [
        {
            "message": {"content": '{"y_D_target": 0.99, "x_B_target": 0.01, "rationale": "r"}'},
            "finish_reason": "stop",
        }
    ],
    "usage": {"prompt_tokens": 10, "completion_tokens": 5},
}

TOML = """
[fast]
base_url = "http://127.0.0.1:9/v1"
model = "smollm2-135m-instruct"
max_concurrency = 3
requests_per_min = 600
price_prompt_per_1m = 0.5
price_completion_per_1m = 2.0

[hosted]
base_url = "https://api.example.invalid/v1"
model = "deepseek-ai/deepseek-v4-flash"
api_key_env = "COLUMNA_TEST_KEY"
"""


# -- selection and precedence ---------------------------------------------------------------
def test_precedence_flags_then_env_then_embedded():
    env = {"COLUMNA_LLM_BASE_URL": "http://e:1/v1", "COLUMNA_LLM_MODEL": "smollm2-x"}
    assert resolve_endpoints(environ={}) is None  # the embedded default
    (s,) = resolve_endpoints(environ=env)
    assert (s.base_url, s.model) == ("http://e:1/v1", "smollm2-x")
    (s,) = resolve_endpoints(base_url="http://f:2/v1", model="smollm2-y", environ=env)
    assert (s.base_url, s.model) == ("http://f:2/v1", "smollm2-y")
    (s,) = resolve_endpoints(
        base_url="http://f:2/v1", model="my-model", family="generic", environ={}
    )
    assert s.family == "generic"


def test_the_family_comes_from_the_flag_then_columna_llm_family():
    env = {"COLUMNA_LLM_BASE_URL": "http://e:1/v1", "COLUMNA_LLM_MODEL": "my-model"}
    with pytest.raises(UnknownReasoningProtocolError, match="--llm-family generic"):
        resolve_endpoints(environ=env)  # a model id of no known family, no family named
    (s,) = resolve_endpoints(environ={**env, "COLUMNA_LLM_FAMILY": "generic"})
    assert s.family == "generic" and ChatClient.from_spec(s).family.name == "generic"
    (s,) = resolve_endpoints(
        base_url="http://f:2/v1",
        model="smollm2-x",
        family="smollm2",
        environ={**env, "COLUMNA_LLM_FAMILY": "generic"},
    )
    assert s.family == "smollm2"  # the flag wins
    with pytest.raises(UnknownReasoningProtocolError, match="valid: nemotron-49b"):
        resolve_endpoints(environ={**env, "COLUMNA_LLM_FAMILY": "no-such-family"})


def test_unknown_family_names_the_flag():
    with pytest.raises(UnknownReasoningProtocolError, match="--llm-family generic"):
        resolve_endpoints(base_url="http://f:2/v1", model="my-model", environ={})


def test_endpoints_file_and_prices(tmp_path):
    path = tmp_path / "ep.toml"
    path.write_text(TOML)
    table = load_endpoints(path)
    assert set(table) == {"fast", "hosted"}
    (fast,) = resolve_endpoints(endpoints_file=path, names=["fast"], environ={})
    assert fast.max_concurrency == 3 and fast.requests_per_min == 600
    assert fast.cost_usd(1_000_000, 500_000) == pytest.approx(0.5 + 1.0)
    (h,) = resolve_endpoints(
        endpoints_file=path, names=["hosted"], environ={"COLUMNA_TEST_KEY": "sk-secret"}
    )
    assert "sk-secret" not in json.dumps(h.manifest())
    (over,) = resolve_endpoints(endpoints_file=path, names=["fast"], max_concurrency=1, environ={})
    assert over.max_concurrency == 1


def test_bad_specs_are_named_errors(tmp_path):
    path = tmp_path / "ep.toml"
    path.write_text(TOML)
    with pytest.raises(UnknownEndpointError, match="valid: fast, hosted"):
        resolve_endpoints(endpoints_file=path, names=["nope"], environ={})
    with pytest.raises(EndpointConfigError, match="scheme"):
        resolve_endpoints(base_url="127.0.0.1:8000/v1", model="smollm2", environ={})
    with pytest.raises(MissingAPIKeyError, match=r"\$COLUMNA_TEST_KEY"):
        resolve_endpoints(endpoints_file=path, names=["hosted"], environ={})
    (tmp_path / "bad.toml").write_text("[x]\nbase_url = 'http://a/v1'\nmodel = 'm'\ntoken = 1\n")
    with pytest.raises(EndpointConfigError, match="unknown keys"):
        load_endpoints(tmp_path / "bad.toml")


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--llm-endpoints", "{toml}", "--llm", "nope"], "unknown endpoint 'nope'"),
        (["--llm-base-url", "localhost:8000/v1", "--llm-model", "smollm2"], "scheme"),
        (["--llm-endpoints", "{toml}", "--llm", "hosted"], "$COLUMNA_TEST_KEY"),
        (["--configs", "import:no_such_module_xyz:Hold"], "No module named"),
    ],
)
def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch, extra, needle):
    monkeypatch.delenv("COLUMNA_TEST_KEY", raising=False)
    path = tmp_path / "ep.toml"
    path.write_text(TOML)
    out = tmp_path / "out"
    args = ["run", "nominal", "--out", str(out)]
    args += [a.replace("{toml}", str(path)) for a in extra]
    if "--configs" not in extra:
        args += ["--configs", "C2"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert not out.exists()


def test_dry_run_shows_endpoint_and_calls_never_the_key(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNA_TEST_KEY", "sk-very-secret")
    path = tmp_path / "ep.toml"
    path.write_text(TOML)
    rc = main(
        [
            *("run", "nominal", "--configs", "C0,C2,C3", "--dry-run"),
            *("--llm-endpoints", str(path), "--llm", "fast,hosted"),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "C2@fast__F=1_zF=0.5__F_step_+20pct__nominal__seed0" in text
    assert "C3@hosted__F=1_zF=0.5__yD_setpoint_+0p5pct__nominal__seed0" in text
    assert "C0__F=1_zF=0.5__F_step_+20pct__nominal__seed0" in text
    assert "LLM calls: 240 " in text  # 4 LLM groups x 5 arms x 12 cycles, up to 3 rounds
    assert "to 720" in text
    assert "key from $COLUMNA_TEST_KEY" in text and "sk-very-secret" not in text


def test_import_supervisor_resolves_from_the_current_directory(tmp_path, monkeypatch):
    (tmp_path / "mysup.py").write_text(
        "import numpy as np\n"
        "class Hold:\n"
        "    def reset(self, *, seed=None, info=None):\n"
        "        pass\n"
        "    def act(self, obs, info):\n"
        "        return np.array([0.99, 0.01], np.float32)\n"
    )
    monkeypatch.chdir(tmp_path)
    rc = main(
        [
            *("run", "nominal", "--configs", "import:mysup:Hold", "--workers", "1"),
            *("--horizon-min", "10", "--out", str(tmp_path / "o"), "--no-progress"),
        ]
    )
    assert rc == 0
    from benchmarks import Store

    recs = Store(tmp_path / "o").records()
    assert len(recs) == 5 and all(r["status"] == "done" for r in recs)


def test_an_import_supervisor_whose_constructor_raises_stops_the_cli_before_any_cell(
    tmp_path, monkeypatch, capsys
):
    (tmp_path / "badsup.py").write_text(
        "class Broken:\n"
        "    def __init__(self):\n"
        "        raise RuntimeError('no calibration file here')\n"
    )
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "o"
    rc = main(["run", "nominal", "--configs", "C0,import:badsup:Broken", "--out", str(out)])
    assert rc == 2 and not out.exists()  # nothing ran, not even C0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "import:badsup:Broken: constructing it failed: RuntimeError: no calibration" in err


# -- the retry policy (MockTransport: the error paths) -----------------------------------------
def _client(responses, **kw):
    seen = []

    def handler(request):
        seen.append(request)
        status, headers = responses[min(len(seen) - 1, len(responses) - 1)]
        if status == 200:
            return httpx.Response(200, json=OK)
        return httpx.Response(status, headers=headers, text="busy")

    c = ChatClient(
        base_url="http://x/v1",
        model="smollm2",
        transport=httpx.MockTransport(handler),
        owner="G1",
        **kw,
    )
    return c, seen


def test_retry_after_is_honoured_capped_and_counted(monkeypatch):
    slept = []
    monkeypatch.setattr(time, "sleep", slept.append)
    pol = RetryPolicy(retry_after_cap_s=2.0)
    c, seen = _client(
        [(429, {"Retry-After": "1"}), (503, {"Retry-After": "30"}), (200, {})], retry=pol
    )
    done = c.complete(MSGS)
    assert done.completion_tokens == 5
    assert slept == [1.0, 2.0]  # 30 s capped at 2 s
    assert (c.retries, c.requests) == (2, 3)
    # measured around the (patched, instant) sleep, not the 3 s asked for
    assert 0 <= c.retry_wait_s < 1.0
    assert all(r.headers["X-Columna-Group"] == "G1" for r in seen)


def test_backoff_without_retry_after_is_bounded_then_the_error_propagates(monkeypatch):
    slept = []
    monkeypatch.setattr(time, "sleep", slept.append)
    pol = RetryPolicy(max_attempts=4, backoff_initial_s=1, backoff_max_s=3, jitter_s=0.5)
    c, seen = _client([(429, {})], retry=pol)
    with pytest.raises(LLMRateLimitError) as info:
        c.complete(MSGS)
    assert info.value.attempts == 4 and len(seen) == 4 and c.retries == 3
    assert len(slept) == 3 and all(0 < s <= 3.5 for s in slept)
    assert slept[0] <= 1.5 and slept[-1] >= 2.0  # exponential, jittered, capped


def test_backoff_at_its_cap_keeps_its_jitter(monkeypatch):
    """Workers backing off together stay spread out once the cap is reached (the cap bounded
    the jittered sum: every capped wait was exactly the cap)."""
    slept = []
    monkeypatch.setattr(time, "sleep", slept.append)
    pol = RetryPolicy(max_attempts=8, backoff_initial_s=1, backoff_max_s=2, jitter_s=0.5)
    c, _ = _client([(503, {})], retry=pol)
    with pytest.raises(LLMServerError):
        c.complete(MSGS)
    capped = slept[1:]  # 2^k past the cap from the second wait on
    assert len(capped) == 6 and all(2.0 < s <= 2.5 for s in capped)
    assert 1.0 <= slept[0] <= 1.5


def test_client_errors_are_not_retried_and_default_is_one_attempt():
    c, seen = _client([(400, {})], retry=RetryPolicy())
    with pytest.raises(LLMServerError):
        c.complete(MSGS)
    assert len(seen) == 1
    c, seen = _client([(429, {"Retry-After": "0"})])
    with pytest.raises(LLMRateLimitError):
        c.complete(MSGS)
    assert len(seen) == 1


def test_retry_after_parsing():
    assert retry_after_s("2") == 2.0
    assert retry_after_s(None) is None and retry_after_s("soon") is None
    assert retry_after_s("Wed, 21 Oct 2015 07:28:00 GMT") == 0.0  # a date in the past
    now = datetime(2015, 10, 21, 7, 26, 20, tzinfo=UTC)  # 100 s before that date
    assert retry_after_s("Wed, 21 Oct 2015 07:28:00 GMT", now=now) == 100.0
    assert retry_after_s("Wed, 21 Oct 2015 07:28:00", now=now) == 100.0  # no zone: UTC


# -- the limiter, across processes ------------------------------------------------------------
def _hold(lim, counter, peak, alive, cond, limit, n):
    """Take a slot ``n`` times; hold each until the expected peak is in flight (a barrier:
    min(limit, processes still running) holders), so that the holders overlap whatever the
    machine's speed, and any extra holder a broken limiter let in is counted."""
    for _ in range(n):
        i = lim.acquire("p")
        with cond:
            counter.value += 1
            peak.value = max(peak.value, counter.value)
            cond.notify_all()
            cond.wait_for(lambda: counter.value >= min(limit, alive.value), timeout=120)
        with cond:
            counter.value -= 1
        lim.release(i)
    with cond:
        alive.value -= 1
        cond.notify_all()


@pytest.mark.integration
@pytest.mark.parametrize("limit", [1, 2])
def test_file_limiter_bounds_holders_across_processes(tmp_path, limit):
    ctx = mp.get_context("spawn")
    lim = FileLimiter(max_concurrency=limit, root=tmp_path)
    counter, peak, alive = ctx.Value("i", 0), ctx.Value("i", 0), ctx.Value("i", 4)
    cond = ctx.Condition()
    args = (lim, counter, peak, alive, cond, limit, 5)
    procs = [ctx.Process(target=_hold, args=args) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(300)
    assert all(p.exitcode == 0 for p in procs)
    assert peak.value == limit  # reached (the barrier), never exceeded


def _grab_and_hang(lim, held):
    lim.acquire("victim")
    held.set()
    time.sleep(600)


@pytest.mark.integration
def test_a_killed_holder_gives_its_slot_back(tmp_path):
    import threading

    ctx = mp.get_context("spawn")
    lim = FileLimiter(max_concurrency=1, root=tmp_path)
    held = ctx.Event()
    p = ctx.Process(target=_grab_and_hang, args=(lim, held))
    p.start()
    try:
        assert held.wait(120)  # the child holds the only slot
        assert lim.health()["in_flight"] == 1
        got: list[int] = []
        waiter = threading.Thread(target=lambda: got.append(lim.acquire()), daemon=True)
        waiter.start()
        waiter.join(1.0)
        assert not got  # a second holder waits while the child holds it
    finally:
        p.kill()
        p.join()
    waiter.join(120)  # the kernel gave the flock back: the waiter gets the slot
    assert got == [0]
    lim.release(0)
    assert lim.health()["in_flight"] == 0


def test_file_limiter_rate(tmp_path):
    lim = FileLimiter(max_concurrency=4, requests_per_min=600, root=tmp_path)  # one per 0.1 s
    t0 = time.monotonic()
    for _ in range(6):
        lim.release(lim.acquire())
    assert time.monotonic() - t0 >= 0.45


def test_a_queued_request_takes_its_rate_token_once_it_has_a_slot(tmp_path):
    """A request queued for a slot takes no rate token until it has one (a token taken
    while queued let the queue out in a burst when slots freed). Ordered by events: no
    clock."""
    import threading

    lim = FileLimiter(max_concurrency=2, requests_per_min=300, root=tmp_path)
    held = [lim.acquire(), lim.acquire()]  # both slots busy
    log: list[str] = []
    waiting = threading.Semaphore(0)
    wait_slot, wait_rate = lim._wait_slot, lim._wait_rate

    def slot():
        log.append("slot?")
        waiting.release()
        return wait_slot()

    def rate():
        log.append("rate")
        return wait_rate()

    lim._wait_slot, lim._wait_rate = slot, rate
    queued = [threading.Thread(target=lim.acquire) for _ in range(2)]
    for t in queued:
        t.start()
    for _ in queued:
        assert waiting.acquire(timeout=60)  # both queued for a slot
    assert "rate" not in log  # no token taken while queued
    for i in held:
        lim.release(i)
    for t in queued:
        t.join(60)
    assert log.count("rate") == 2 and log.index("rate") > log.index("slot?", 1)


def test_spec_validation_rejects_nonsense():
    with pytest.raises(EndpointConfigError, match="max_concurrency"):
        EndpointSpec(
            name="a", base_url="http://a/v1", model="smollm2", max_concurrency=0
        ).validate()
    # a name ends cell ids and file names: "groq/llama" failed only when the store wrote
    for bad in ("groq/llama", "a b", "", "x@y"):
        with pytest.raises(EndpointConfigError, match="letters, digits"):
            EndpointSpec(name=bad, base_url="http://a/v1", model="smollm2").validate()
    with pytest.raises(UnknownConfigError, match="letters, digits"):
        get_config("C2@groq/llama")


_NEMO = "nvidia/nemotron-3-super-120b"


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"price_prompt_per_1m": "0.27"}, "price_prompt_per_1m must be a finite number"),
        ({"price_completion_per_1m": float("inf")}, "price_completion_per_1m"),
        ({"price_prompt_per_1m": -1.0}, "≥ 0"),
        ({"requests_per_min": float("nan")}, "requests_per_min must be a finite number"),
        ({"requests_per_min": True}, "requests_per_min"),
        ({"max_concurrency": "4"}, "max_concurrency must be a whole number"),
        ({"model": _NEMO, "top_p": 0.8}, "temperature and top_p are pinned together"),
        ({"model": _NEMO, "temperature": 0.3}, "pinned together"),
        ({"model": _NEMO, "reasoning_budget": 1024}, "reasoning_budget .* given with"),
        ({"model": _NEMO, "temperature": "0.3", "top_p": 0.9}, "temperature must be a number"),
        (
            {"model": _NEMO, "temperature": 0.3, "top_p": 0.9, "reasoning_budget": 10.5},
            "whole number of tokens",
        ),
    ],
)
def test_spec_values_that_would_fail_later_are_refused_before_the_sweep(fields, match):
    """Each went through, then failed at the first request or the report, or was dropped."""
    kw = {"name": "e", "base_url": "http://127.0.0.1:9/v1", "model": "m", "family": "generic"}
    with pytest.raises(EndpointConfigError, match=match):
        EndpointSpec(**{**kw, **fields}).validate({})


def test_the_endpoint_entries_this_package_writes_validate(tmp_path):
    """The endpoints files of the docs and doe-select's pinned entries (reasoning off, on)."""
    import re
    from pathlib import Path

    from benchmarks.doe import endpoint_entry, select_sampling

    docs = (Path(__file__).parents[1] / "docs" / "benchmarking.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", docs, re.S)
    path = tmp_path / "ep.toml"
    for text in (TOML, *blocks):
        path.write_text(text)
        for spec in load_endpoints(path).values():
            spec.validate({"COLUMNA_TEST_KEY": "k", "DEEPSEEK_API_KEY": "k"})
    assert blocks
    endpoint = {"base_url": "https://x.invalid/v1", "model": _NEMO, "requests_per_min": 60}
    for setting in ("T=0.3_p=0.95_R=off", "T=0.6_p=0.9_R=on1024"):
        sel = select_sampling([_doe_rec(setting, s, 0.004) for s in range(5)])
        path.write_text(endpoint_entry("pinned", endpoint, sel))
        (spec,) = load_endpoints(path).values()
        assert spec.validate({}).sampling().label == setting


def test_loopback_requests_never_go_through_a_proxy(monkeypatch):
    """With $HTTP_PROXY set (a proxy that cannot reach this machine's loopback), the client
    and the embedded server's readiness probe still reach 127.0.0.1 directly."""
    import subprocess
    import sys

    from scripted_openai import ScriptedServer
    from supervisors.llm.local import _wait_ready

    for var in ("NO_PROXY", "no_proxy"):
        monkeypatch.delenv(var, raising=False)
    for var in ("HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy"):
        monkeypatch.setenv(var, "http://proxy.invalid:3128")
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with ScriptedServer() as server:
            c = ChatClient(base_url=server.base_url, model="m", family="generic")
            assert c.complete(MSGS).completion_tokens == 20
            _wait_ready(proc, server.base_url, 20.0)  # LocalServerError: not ready, before
    finally:
        proc.kill()
        proc.wait()


def test_a_record_directory_of_another_model_is_refused_and_left_as_it_was(tmp_path):
    """A resume on another model is refused by the store, but the record directory's
    endpoints.json was written before: the tapes then named a model they are not from."""
    from benchmarks.llm import ENDPOINTS_FILE, llm_runtime, recorded_endpoints
    from supervisors.llm.errors import RecordingMismatchError

    def spec(model):
        return EndpointSpec(name="ep", base_url="http://127.0.0.1:9/v1", model=model)

    with llm_runtime(["C2_v2"], endpoints=[spec("smollm2-a")], record=tmp_path):
        pass
    before = (tmp_path / ENDPOINTS_FILE).read_bytes()
    with pytest.raises(RecordingMismatchError, match="another directory"):
        with llm_runtime(["C2_v2"], endpoints=[spec("smollm2-b")], record=tmp_path):
            pass
    assert (tmp_path / ENDPOINTS_FILE).read_bytes() == before
    moved = replace(spec("smollm2-a"), base_url="http://127.0.0.1:10/v1", max_concurrency=2)
    with llm_runtime(["C2_v2"], endpoints=[moved], record=tmp_path):  # same model elsewhere
        pass
    assert recorded_endpoints(tmp_path)[0].base_url == "http://127.0.0.1:10/v1"


# -- the sampling design of experiments ---------------------------------------------------
def test_doe_dry_run_lists_225_runs_and_the_calls(capsys):
    rc = main(
        [
            *("run", "doe", "--configs", "C2_v2", "--dry-run"),
            *("--llm-base-url", "https://api.deepseek.com/v1"),
            *("--llm-model", "deepseek-ai/deepseek-v4-flash"),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "225 cells in 225 groups (runs)" in out
    assert "LLM calls: 2700 " in out and "to 8100" in out  # 225 runs x 12 cycles (x3 rounds)
    assert "C2_v2~T=0.3_p=0.95_R=on1024__F=1_zF=0.5__hold__nominal__seed4" in out


def test_a_family_without_reasoning_rejects_the_on_cells_before_the_sweep(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["run", "doe", "--configs", "C2_v2", "--out", str(out)])  # the embedded model
    assert rc == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "ReasoningNotSupportedError" in err and "R=off" in err


def test_reasoning_budgets_map_onto_the_families():
    from supervisors.llm.families import FAMILIES, Sampling

    ds = ChatClient(
        base_url="http://x/v1",
        model="deepseek-ai/deepseek-v4-flash",
        sampling=Sampling(temperature=0.3, top_p=0.8, reasoning_budget=1024),
    )
    body = ds.request_body(MSGS, reasoning=False)
    assert body["chat_template_kwargs"] == {"thinking": True, "reasoning_effort": "medium"}
    assert (body["temperature"], body["top_p"]) == (0.3, 0.8)
    assert (
        FAMILIES["deepseek-v4"].reasoning_body(4096)["chat_template_kwargs"]["reasoning_effort"]
        == "high"
    )
    assert FAMILIES["nemotron-120b"].reasoning_body(1024)["reasoning_budget"] == 1024
    off = ChatClient(
        base_url="http://x/v1",
        model="deepseek-ai/deepseek-v4-flash",
        sampling=Sampling(temperature=0.0, top_p=1.0),
    )
    assert off.request_body(MSGS, reasoning=True)["chat_template_kwargs"] == {"thinking": False}
    from supervisors.llm import ReasoningNotSupportedError

    with pytest.raises(ReasoningNotSupportedError, match="no reasoning switch"):
        ChatClient(
            base_url="http://x/v1",
            model="smollm2",
            sampling=Sampling(temperature=0.3, top_p=0.95, reasoning_budget=1024),
        )


def _doe_rec(setting, seed, iae, *, wall=1.0, tokens=50, status="done"):
    return {
        "config": f"C2_v2~{setting}",
        "seed": seed,
        "iae": iae,
        "status": status,
        "cycle_wall_s": [wall] * 12,
        "llm_cycles": [{"completion_tokens": tokens}] * 12,
    }


def test_selection_rule_fallback_and_tie_break():
    from benchmarks.doe import select_sampling

    A, B, C = "T=0.3_p=0.95_R=off", "T=0.6_p=0.95_R=off", "T=1_p=0.95_R=off"
    recs = [_doe_rec(A, s, 0.004 + 0.001 * s) for s in range(5)]  # passes
    recs += [_doe_rec(B, s, 0.002 + 0.0001 * s, wall=70.0) for s in range(5)]  # too slow
    recs += [_doe_rec(C, s, 0.001, tokens=2000) for s in range(5)]  # too verbose
    sel = select_sampling(recs)
    assert sel.chosen.sampling == A and not sel.fallback
    assert [s.passes for s in sel.settings] == [True, False, False]
    # nothing passes: the lowest mean IAE, with fallback recorded
    bad = [_doe_rec(A, s, 0.5 + 0.01 * s) for s in range(5)]
    bad += [_doe_rec(B, s, 0.3 + 0.01 * s) for s in range(5)]
    sel = select_sampling(bad)
    assert sel.fallback and sel.chosen.sampling == B
    # a tie on mean IAE: the lower wall-clock P95 wins, then the id
    tie = [_doe_rec(A, s, 0.001, wall=2.0) for s in range(5)]
    tie += [_doe_rec(B, s, 0.001, wall=1.0) for s in range(5)]
    tie += [_doe_rec(C, s, 0.001, wall=1.0) for s in range(5)]
    sel = select_sampling(tie)
    assert sel.chosen.sampling == B  # B and C tie on wall too: "…T=0.6…" < "…T=1…"
    # a failed seed cannot pass; one seed has no CI and cannot pass
    one = [_doe_rec(A, 0, 0.001)]
    fail = [_doe_rec(B, s, 0.001, status="failed" if s == 0 else "done") for s in range(5)]
    sel = select_sampling(one + fail)
    assert sel.fallback and all(not s.passes for s in sel.settings)


def test_a_doe_setting_counts_seeds_not_records():
    """One seed recorded twice read as two seeds and passed; a NaN IAE was a mean of NaN
    that the fallback could pick; the confirmation starts past the last seed run."""
    from benchmarks.doe import select_sampling

    A, B = "T=0.3_p=0.95_R=off", "T=0.6_p=0.95_R=off"
    twice = [_doe_rec(A, 0, 0.001), _doe_rec(A, 0, 0.0011)]
    late = [_doe_rec(B, s, 0.004 + 0.001 * s) for s in (3, 4)]
    sel = select_sampling(twice + late)
    a, b = sel.settings
    assert (a.seeds, a.passes, a.ci_upper) == (1, False, None)
    assert sel.chosen.sampling == B and (b.seeds, b.last_seed) == (2, 4)
    nan = select_sampling([_doe_rec(A, s, float("nan")) for s in range(3)] + late)
    assert nan.settings[0].failed == 3 and nan.chosen.sampling == B
