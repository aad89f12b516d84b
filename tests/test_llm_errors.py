"""Every error path of the LLM client and agent, over ``httpx.MockTransport``."""

import json
import tracemalloc

import httpx
import numpy as np
import pytest

from scripted_openai import ScriptedServer
from supervisors.llm import (
    Cassette,
    CassetteCorruptError,
    CassetteMissError,
    ChatClient,
    Completion,
    CriticLoopLimitError,
    LLMEndpointUnreachableError,
    LLMError,
    LLMRateLimitError,
    LLMResponseFormatError,
    LLMServerError,
    LLMSupervisor,
    MissingAPIKeyError,
    MissingBackendConfigError,
    MissingUsageError,
    UnknownReasoningProtocolError,
    parse_proposal,
)
from supervisors.llm.errors import LLMResponseParseError
from supervisors.llm.prompts import PROMPTS, V2_ADDITION

KEY = "sk-test-SECRET-0123456789"
OBS = np.zeros(15, np.float32)
INFO = {
    "t_min": 5.0,
    "y_D": 0.9861,
    "x_B": 0.0183,
    "LT": 2.8,
    "VB": 3.3,
    "F": 1.2,
    "zF": 0.5,
    "qF": 1.0,
    "iae_total": 0.0123,
}


def reply(content, *, usage=True, finish="stop", status=200):
    body = {
        "model": "m",
        "choices": [
            {"message": {"role": "assistant", "content": content}, "finish_reason": finish}
        ],
    }
    if usage:
        body["usage"] = {"prompt_tokens": 120, "completion_tokens": 30}
    return httpx.Response(status, json=body)


def client(handler, **kw):
    kw.setdefault("family", "generic")
    return ChatClient(
        base_url="http://llm.test/v1",
        model="test-model",
        api_key=KEY,
        transport=httpx.MockTransport(handler),
        **kw,
    )


_USAGE = {"prompt_tokens": 5, "completion_tokens": 3}
_INFINITE_USAGE = (
    b'{"choices": [{"message": {"content": "x"}}], '
    b'"usage": {"prompt_tokens": Infinity, "completion_tokens": 3}}'
)


def _json(body):
    return httpx.Response(200, json=body)


def _body(*, usage):
    return {"choices": [{"message": {"content": good()}, "finish_reason": "stop"}], "usage": usage}


def good(y=0.99, x=0.01):
    return json.dumps({"y_D_target": y, "x_B_target": x, "rationale": "hold the spec"})


def _raise(exc):
    def handler(request):
        raise exc

    return handler


@pytest.mark.parametrize(
    ("handler", "error"),
    [
        (_raise(httpx.ConnectError("connection refused")), LLMEndpointUnreachableError),
        (_raise(httpx.ReadTimeout("read timed out")), LLMEndpointUnreachableError),
        (lambda r: httpx.Response(429, text="slow down"), LLMRateLimitError),
        (lambda r: httpx.Response(500, text="boom"), LLMServerError),
        (lambda r: httpx.Response(503, text="unavailable"), LLMServerError),
        (lambda r: httpx.Response(200, text="<html>not json</html>"), LLMResponseFormatError),
        (lambda r: reply(None), LLMResponseFormatError),
        (lambda r: reply("   "), LLMResponseFormatError),
        (lambda r: httpx.Response(200, json={"choices": []}), LLMResponseFormatError),
        (lambda r: reply(good(), usage=False), MissingUsageError),
        # malformed shapes a named error too (AttributeError, TypeError, ValueError before)
        (
            lambda r: _json({"choices": [{"message": "hello"}], "usage": _USAGE}),
            LLMResponseFormatError,
        ),
        (
            lambda r: _json(_body(usage={"prompt_tokens": None, "completion_tokens": 3})),
            MissingUsageError,
        ),
        (
            lambda r: _json(_body(usage={"prompt_tokens": "abc", "completion_tokens": 3})),
            MissingUsageError,
        ),
        # JSON's Infinity (Python's json reads it): int() of it raised OverflowError
        (lambda r: httpx.Response(200, content=_INFINITE_USAGE), MissingUsageError),
        # no count a bill can be made of (int() read them as -500, 12, 1, 77 before)
        *(
            (lambda r, u=usage: _json(_body(usage=u)), MissingUsageError)
            for usage in (
                {"prompt_tokens": -500, "completion_tokens": 20},
                {"prompt_tokens": 12.9, "completion_tokens": 3},
                {"prompt_tokens": 5, "completion_tokens": True},
                {"prompt_tokens": "77", "completion_tokens": 1},
            )
        ),
    ],
)
def test_transport_and_format_errors_are_named(handler, error):
    c = client(handler)
    with pytest.raises(error) as exc:
        c.complete([{"role": "user", "content": "hi"}])
    assert isinstance(exc.value, LLMError)
    assert KEY not in str(exc.value) and KEY not in repr(c)


def test_unreachable_names_the_url_and_429_is_a_server_error():
    with pytest.raises(LLMEndpointUnreachableError, match=r"http://llm\.test/v1/chat/completions"):
        client(_raise(httpx.ConnectError("refused"))).complete([])
    with pytest.raises(LLMServerError) as exc:
        client(lambda r: httpx.Response(429, text="x" * 900)).complete([])
    assert exc.value.status == 429 and len(exc.value.body) == 500


def test_configuration_errors_at_construction(monkeypatch):
    for var in ("COLUMNA_LLM_BASE_URL", "COLUMNA_LLM_MODEL", "COLUMNA_LLM_API_KEY"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(MissingBackendConfigError, match=r"base_url.*model"):
        ChatClient()
    with pytest.raises(MissingAPIKeyError):
        ChatClient(base_url="http://x/v1", model="m", family="generic", require_api_key=True)
    with pytest.raises(UnknownReasoningProtocolError, match="generic"):
        ChatClient(base_url="http://x/v1", model="some-new-model")
    monkeypatch.setenv("COLUMNA_LLM_BASE_URL", "http://env.test/v1")
    monkeypatch.setenv("COLUMNA_LLM_MODEL", "deepseek/deepseek-v4-flash")
    monkeypatch.setenv("COLUMNA_LLM_API_KEY", KEY)
    c = ChatClient(provider={"order": ["novita"]})
    assert c.base_url == "http://env.test/v1" and c.family.name == "deepseek-v4"
    body = c.request_body([{"role": "user", "content": "u"}], reasoning=False)
    assert body["provider"] == {"order": ["novita"], "allow_fallbacks": False}
    assert body["temperature"] == 1.0 and body["chat_template_kwargs"] == {"thinking": False}
    assert KEY not in json.dumps(c.manifest()) and KEY not in repr(c)


def test_family_request_options():
    sent = []

    def handler(request):
        sent.append(json.loads(request.content))
        assert request.headers["authorization"] == f"Bearer {KEY}"
        return reply(good())

    c = ChatClient(
        base_url="http://llm.test/v1",
        model="nvidia/llama-3.3-nemotron-super-49b",
        api_key=KEY,
        transport=httpx.MockTransport(handler),
        seed=7,
    )
    c.complete([{"role": "system", "content": "S"}, {"role": "user", "content": "U"}])
    c.complete(
        [{"role": "system", "content": "S"}, {"role": "user", "content": "U"}], reasoning=True
    )
    assert sent[0]["messages"][0]["content"] == "/no_think S" and sent[0]["max_tokens"] == 512
    assert sent[1]["messages"][0]["content"] == "S" and sent[1]["max_tokens"] == 4096
    assert sent[0]["seed"] == 7 and sent[0]["temperature"] == 0.6 and sent[0]["top_p"] == 0.95
    n = ChatClient(base_url="http://x/v1", model="nvidia/nemotron-3-super-120b", api_key=KEY)
    b = n.request_body([], reasoning=True)
    assert b["chat_template_kwargs"] == {"enable_thinking": True} and b["reasoning_budget"] == 4096


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"y_D_target": 0.99, "x_B_target": 0.0', "no JSON object"),  # truncated by max_tokens
        ("I think 0.99 is good", "no JSON object"),
        ('{"y_D_target": 0.99, "x_B_target": 0.01}', "missing"),
        ('{"y_D_target": 0.99, "x_B_target": 0.01, "rationale": "r", "extra": 1}', "extra"),
        ('{"y_D_target": "high", "x_B_target": 0.01, "rationale": "r"}', "finite number"),
        ('{"y_D_target": 0.99, "x_B_target": 0.01, "rationale": ""}', "rationale"),
        ("{'y_D_target': 0.99}", "invalid JSON"),
        # an integer too large for a float (an OverflowError escaped the Critic before)
        ('{"y_D_target": 1' + "0" * 400 + ', "x_B_target": 0.01, "rationale": "r"}', "finite"),
    ],
)
def test_parse_failures(text, match):
    with pytest.raises(LLMResponseParseError, match=match):
        parse_proposal(text)


def test_parse_tolerates_control_characters_and_prose():
    p = parse_proposal('Sure! {"y_D_target": 0.985, "x_B_target": 0.012, "rationale": "a\tb"}')
    assert (p.y_D_target, p.x_B_target) == (0.985, 0.012)


def _scripted(replies):
    it = iter(replies)
    seen = []

    def handler(request):
        seen.append(json.loads(request.content))
        return reply(next(it))

    return handler, seen


def test_a_client_error_mid_cycle_is_raised_with_the_answered_rounds_logged():
    answers = iter([reply("no json here"), httpx.Response(503, text="down")])
    agent = LLMSupervisor(client=client(lambda r: next(answers)), history=0)
    agent.reset()
    with pytest.raises(LLMServerError):
        agent.act(OBS, INFO)
    (row,) = agent.log  # the first round's reply and tokens are kept, the failure named
    assert row.replies[0] == "no json here" and row.verdicts == ["revise", "error"]
    assert row.prompt_tokens == 120 and row.target is None and "LLMServerError" in row.reasons[-1]


@pytest.mark.parametrize(
    "bad",
    [
        json.dumps({"y_D_target": 1.4, "x_B_target": 0.01, "rationale": "r"}),  # out of range
        json.dumps({"y_D_target": 0.2, "x_B_target": 0.6, "rationale": "r"}),  # y_D <= x_B
        '{"y_D_target": "0.99", "x_B_target": 0.01, "rationale": "r"}',  # string number
        '{"y_D_target": 0.99, "x_B_target": 0.01',  # truncated
    ],
)
def test_bad_replies_are_revised_with_feedback(bad):
    handler, seen = _scripted([bad, good()])
    agent = LLMSupervisor(client=client(handler), history=0)
    agent.reset()
    target = agent.act(OBS, INFO)
    np.testing.assert_allclose(target, [0.99, 0.01], rtol=1e-6)
    rec = agent.log[-1]
    assert rec.rounds == 2 and rec.verdicts == ["revise", "accept"] and not rec.escalated
    assert "critic feedback on previous proposal:" in seen[1]["messages"][1]["content"]
    assert seen[1]["max_tokens"] == 2048  # revise rounds ask for reasoning (generic: 512/2048)


def test_escalate_reemits_last_accepted_and_counts():
    bad = json.dumps({"y_D_target": 0.1, "x_B_target": 0.5, "rationale": "r"})
    handler, _ = _scripted([good(0.985, 0.012), bad, bad, bad])
    agent = LLMSupervisor(client=client(handler))
    agent.reset()
    agent.act(OBS, INFO)
    target = agent.act(OBS, dict(INFO, t_min=10.0))
    np.testing.assert_allclose(target, [0.985, 0.012], rtol=1e-6)
    assert agent.escalations == 1 and agent.log[-1].escalated and agent.log[-1].rounds == 3


def test_budget_exhausted_with_nothing_accepted_raises():
    bad = json.dumps({"y_D_target": 0.1, "x_B_target": 0.5, "rationale": "r"})
    handler, _ = _scripted([bad, bad, bad])
    agent = LLMSupervisor(client=client(handler))
    agent.reset()
    with pytest.raises(CriticLoopLimitError, match="3 Optimizer rounds"):
        agent.act(OBS, INFO)


def test_plausibility_rule_is_soft():
    low = json.dumps({"y_D_target": 0.5, "x_B_target": 0.01, "rationale": "r"})
    handler, _ = _scripted([low, low, low])
    agent = LLMSupervisor(client=client(handler))
    agent.reset()
    target = agent.act(OBS, INFO)  # third time it is accepted (the rule is skipped)
    assert target[0] == pytest.approx(0.5) and agent.log[-1].verdicts == [
        "revise",
        "revise",
        "accept",
    ]


def test_observer_reports_the_mvs_actually_applied():
    handler, seen = _scripted([good()])
    agent = LLMSupervisor(client=client(handler), history=0)
    agent.reset()
    agent.act(OBS, dict(INFO, LT=3.141, VB=2.718))
    user = seen[0]["messages"][1]["content"]
    assert "LT = 3.141" in user and "VB = 2.718" in user and "t = 5.0 min" in user
    assert "y_D = 0.9861" in user and "IAE so far = 0.0123" in user


def test_v2_is_v1_plus_exactly_one_instruction():
    v1, v2 = PROMPTS["v1"].system, PROMPTS["v2_disambiguated"].system
    assert v2 == v1 + V2_ADDITION and V2_ADDITION.count(". ") == 0
    assert PROMPTS["v1"].sha256 != PROMPTS["v2_disambiguated"].sha256
    assert "0.99" not in v1 and "0.99" in V2_ADDITION  # v1 says nothing about the spec


def test_cassette_records_then_replays_with_no_network(tmp_path):
    handler, _ = _scripted([good(0.98, 0.02)])
    path = tmp_path / "c.jsonl"
    rec = client(handler, cassette=Cassette(path, mode="record"))
    a = rec.complete([{"role": "user", "content": "u"}])

    def no_network(request):
        raise AssertionError("replay made a live call")

    rep = client(no_network, cassette=Cassette(path, mode="replay"))
    b = rep.complete([{"role": "user", "content": "u"}])
    assert a.content == b.content and a.raw == b.raw and a.request_hash == b.request_hash
    with pytest.raises(CassetteMissError):
        rep.complete([{"role": "user", "content": "something else"}])
    with pytest.raises(CassetteMissError):
        Cassette(tmp_path / "missing.jsonl", mode="replay")


def _outcome(c: ChatClient, messages) -> str:
    """What a cell sees of one request: the reply, or the error's class and message."""
    try:
        return c.complete(messages).content
    except LLMError as exc:
        return f"{type(exc).__name__}: {exc}"


def test_a_failed_request_is_recorded_in_its_place_and_replayed_at_its_turn(tmp_path, closed_url):
    """Three arms send the same request (one start state): the second's endpoint is
    unreachable. Replay gives each arm what it got (the failure was not recorded, so the
    second arm got the third's reply and the third missed)."""
    n = iter(range(100))

    def answer(msgs):  # a sampling endpoint: another reply to each request
        return {"y_D_target": 0.99, "x_B_target": 0.01, "rationale": f"#{next(n)}"}

    path = tmp_path / "g.jsonl"
    msgs = [{"role": "system", "content": "s"}, {"role": "user", "content": "same start"}]
    with ScriptedServer(answer=answer) as server:
        cas = Cassette(path, mode="record", fresh=True)
        live = [
            _outcome(ChatClient(base_url=url, model="m", family="generic", cassette=cas), msgs)
            for url in (server.base_url, closed_url, server.base_url)
        ]
    assert "#0" in live[0] and live[1].startswith("LLMEndpointUnreachableError") and "#1" in live[2]
    cas = Cassette(path, mode="replay")
    replayed = [
        _outcome(ChatClient(base_url=closed_url, model="m", family="generic", cassette=cas), msgs)
        for _ in range(3)
    ]
    assert replayed == live


@pytest.mark.parametrize(
    ("handler", "error", "fields"),
    [
        (
            lambda r: httpx.Response(503, text="down", headers={"Retry-After": "7"}),
            LLMServerError,
            {"status": 503, "body": "down", "retry_after_s": 7.0},
        ),
        (
            lambda r: reply(None, finish="length"),
            LLMResponseFormatError,
            {"prompt_tokens": 120, "completion_tokens": 30},
        ),
        (lambda r: reply(good(), usage=False), MissingUsageError, {}),
    ],
)
def test_a_recorded_failure_replays_as_its_class_with_its_fields_and_tokens(
    tmp_path, handler, error, fields
):
    from benchmarks.work import classify_failure

    path = tmp_path / "g.jsonl"
    rec = client(handler, cassette=Cassette(path, mode="record"))
    with pytest.raises(error) as live:
        rec.complete([{"role": "user", "content": "u"}])
    rep = client(
        _raise(AssertionError("replay made a live call")), cassette=Cassette(path, mode="replay")
    )
    with pytest.raises(error) as again:
        rep.complete([{"role": "user", "content": "u"}])
    assert type(again.value) is type(live.value) and str(again.value) == str(live.value)
    assert classify_failure(again.value) == classify_failure(live.value)
    assert {k: getattr(again.value, k) for k in fields} == fields
    # a reply without content was billed: counted live and on replay alike
    assert (rep.prompt_tokens, rep.completion_tokens) == (rec.prompt_tokens, rec.completion_tokens)


def test_a_reply_without_content_counts_the_tokens_it_was_billed():
    c = client(lambda r: reply(None, finish="length"))
    with pytest.raises(LLMResponseFormatError, match="null"):
        c.complete([{"role": "user", "content": "u"}], reasoning=True)
    assert (c.prompt_tokens, c.completion_tokens) == (120, 30)  # (0, 0) before


def _completion(text: str) -> Completion:
    raw = {"choices": [{"message": {"content": text}}], "usage": _USAGE}
    return Completion(
        content=text,
        reasoning=None,
        finish_reason="stop",
        prompt_tokens=5,
        completion_tokens=3,
        latency_s=0.1,
        model="m",
        raw=raw,
    )


def test_a_tape_cut_short_mid_write_keeps_its_complete_lines(tmp_path):
    path = tmp_path / "g.jsonl"
    cas = Cassette(path, mode="record", fresh=True)
    cas.store({"a": 1}, _completion("first"))
    with path.open("a") as fh:
        fh.write('{"key": "abc", "request": {"a"')  # killed mid-write
    assert Cassette(path, mode="replay").lookup({"a": 1}).content == "first"
    cas = Cassette(path, mode="record")  # appending after the cut line: on a line of its own
    cas.store({"a": 2}, _completion("second"))
    rep = Cassette(path, mode="replay")
    assert [rep.lookup({"a": i}).content for i in (1, 2)] == ["first", "second"]
    assert len(rep) == 2


def test_a_tape_corrupt_before_its_last_line_is_a_named_error(tmp_path):
    path = tmp_path / "g.jsonl"
    Cassette(path, mode="record").store({"a": 1}, _completion("first"))
    path.write_text("not json\n" + path.read_text())
    for mode in ("replay", "record"):
        with pytest.raises(CassetteCorruptError, match=r"g\.jsonl, line 1"):
            Cassette(path, mode=mode)


def test_recording_keeps_no_exchange_in_memory(tmp_path):
    cas = Cassette(tmp_path / "g.jsonl", mode="record")
    trace = "r" * 30_000  # a reasoning trace, say
    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        for i in range(40):  # 40 distinct 30 kB replies: 1.2 MB if kept
            cas.store({"n": i}, _completion(f"{i}{trace}"))
        held, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert held - base < 400_000 and len(cas) == 40


def test_async_client_and_concurrent_cells_do_not_mix():
    """Eight cells' requests in flight at once on a real server (it holds each until all 8
    have arrived): every reply reaches its own cell, and the token counts add up (a lost
    update across the awaits counted one request's tokens)."""
    import asyncio

    from scripted_openai import MODEL, ScriptedServer

    def answer(messages):
        i = int(messages[-1]["content"].split()[1])  # echo the cell number into the reply
        return {"y_D_target": 0.9 + i / 1000, "x_B_target": 0.01, "rationale": f"cell {i}"}

    with ScriptedServer(answer=answer, hold_until=8, hold_timeout_s=30.0) as server:
        c = ChatClient(base_url=server.base_url, model=MODEL, family="generic")

        async def main():
            return await asyncio.gather(
                *[c.acomplete([{"role": "user", "content": f"cell {i}"}]) for i in range(8)]
            )

        outs = asyncio.run(main())
        assert server.max_in_flight == 8  # all eight at once: the awaits interleaved
    for i, out in enumerate(outs):
        assert parse_proposal(out.content).y_D_target == pytest.approx(0.9 + i / 1000)
    assert (c.prompt_tokens, c.completion_tokens) == (8 * 100, 8 * 20)  # counted as complete's


def test_openrouter_never_falls_back():
    c = ChatClient(
        base_url="https://openrouter.ai/api/v1", model="deepseek/deepseek-v4-flash", api_key=KEY
    )
    assert c.request_body([], reasoning=False)["provider"] == {"allow_fallbacks": False}


def test_whole_float_token_counts_are_counts():
    """A server (or a tape recorded from one) writing 12.0 bills 12 tokens: refusing it
    would break the replay of such tapes; a fraction stays refused."""
    from supervisors.llm.client import completion_from_json
    from supervisors.llm.errors import MissingUsageError

    reply = {"choices": [{"message": {"content": "{}"}, "finish_reason": "stop"}]}
    done = completion_from_json(
        {**reply, "usage": {"prompt_tokens": 12.0, "completion_tokens": 3}}, 0.1
    )
    assert (done.prompt_tokens, done.completion_tokens) == (12, 3)
    assert type(done.prompt_tokens) is int
    with pytest.raises(MissingUsageError):
        completion_from_json(
            {**reply, "usage": {"prompt_tokens": 12.5, "completion_tokens": 3}}, 0.1
        )
