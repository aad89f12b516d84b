"""The LLM supervisor against the real embedded model (llama.cpp + SmolLM2-135M), and a
replay of the recorded run with no server at all."""

import concurrent.futures as cf

import gymnasium as gym
import numpy as np
import pytest

import columna_gym  # noqa: F401
from columna_gym.rollout import rollout
from conftest import LLM
from gate import CounterfactualGate
from supervisors.llm import Cassette, ChatClient, LLMSupervisor

CYCLES = 3

# every test here talks to the one embedded server of its test worker (conftest.llm_server)
pytestmark = list(LLM)


@pytest.fixture(scope="module")
def endpoint(llm_server):
    return llm_server


def _check_rounds(log):
    """Each cycle's Critic rounds as the loop runs them: revisions, then one accept or
    escalate that ends the cycle; an accepted cycle's target is its last reply's proposal."""
    from supervisors.llm import parse_proposal

    for rec in log:
        assert len(rec.verdicts) == len(rec.replies) == rec.rounds >= 1
        assert rec.verdicts[:-1] == ["revise"] * (rec.rounds - 1)
        assert rec.verdicts[-1] == ("escalate" if rec.escalated else "accept")
        if not rec.escalated:
            p = parse_proposal(rec.replies[-1])
            assert rec.target == pytest.approx((p.y_D_target, p.x_B_target))


def _episode(client, *, gated=False, scenario="F_step_-20pct", prompt="v2_disambiguated"):
    env = gym.make(
        "columna/ColumnA-v1", scenario=scenario, mpc="paper_agent", horizon_min=5.0 * CYCLES
    )
    if gated:
        env = CounterfactualGate(env)
    agent = LLMSupervisor(client=client, prompt=prompt)
    res = rollout(env, agent.act, seed=0, on_reset=lambda i: agent.reset(seed=0, info=i))
    return res, agent, env


def test_c2_episode_against_the_local_server_then_replayed(endpoint, tmp_path, closed_url):
    path = tmp_path / "cassette.jsonl"
    live = ChatClient(
        base_url=endpoint.base_url, model=endpoint.model, cassette=Cassette(path, mode="record")
    )
    res, agent, _ = _episode(live)
    assert res.steps == CYCLES and len(agent.log) == CYCLES
    rec = agent.log[0]
    assert rec.prompt_tokens > 50 and rec.completion_tokens > 5 and rec.latency_s > 0
    _check_rounds(agent.log)

    # replay: no server (a closed port), byte-identical replies, the same trajectory
    dead = ChatClient(
        base_url=closed_url,
        model=endpoint.model,
        cassette=Cassette(path, mode="replay"),
    )
    res2, agent2, _ = _episode(dead)
    assert [r.replies for r in agent2.log] == [r.replies for r in agent.log]
    assert res2.iae == res.iae
    np.testing.assert_array_equal(res2.trajectory["y_D"], res.trajectory["y_D"])


def test_c3_episode_behind_the_gate(endpoint):
    client = ChatClient(base_url=endpoint.base_url, model=endpoint.model)
    res, agent, env = _episode(client, gated=True)
    assert res.steps == len(agent.log)
    assert len(env.decisions) == len(agent.log) >= 1
    _check_rounds(agent.log)
    # each verdict is the one its margins call for (the paper's gate: every margin ≥ −1e-6)
    for d, rec in zip(env.decisions, agent.log, strict=True):
        assert d.proposal == pytest.approx(rec.target)  # the gate judged what was proposed
        worst = min(d.margins.values())
        if d.verdict == "admit":
            assert worst >= -1e-6 and d.executed == pytest.approx(d.proposal)
        else:
            assert d.margins[d.trigger] < -1e-6
            assert d.substitute is None if d.verdict == "fatal" else d.executed == d.substitute


def test_concurrent_cells_against_one_server_do_not_mix(endpoint):
    """Greedy decoding makes each cell deterministic: run three cells at once and one by
    one, and each gets its own replies."""
    scenarios = ["F_step_+20pct", "zF_step_+10pct", "hold"]

    def cell(scenario):
        client = ChatClient(base_url=endpoint.base_url, model=endpoint.model)
        _, agent, _ = _episode(client, scenario=scenario)
        return [r.replies for r in agent.log]

    serial = [cell(s) for s in scenarios]
    with cf.ThreadPoolExecutor(max_workers=3) as pool:
        parallel = list(pool.map(cell, scenarios))
    assert parallel == serial


def test_v1_prompt_on_the_tiny_model_is_a_counted_critic_limit(endpoint):
    """Under the paper's v1 prompt SmolLM2-135M proposes x_B_target = 1.0 ≥ y_D_target: the
    Critic revises twice, and with nothing accepted yet the cycle ends in the named
    CriticLoopLimitError — no default setpoint — with the cycle's row still logged."""
    from supervisors.llm import CriticLoopLimitError, parse_proposal

    client = ChatClient(base_url=endpoint.base_url, model=endpoint.model)
    env = gym.make("columna/ColumnA-v1", scenario="F_step_-20pct", mpc="paper_agent")
    agent = LLMSupervisor(client=client, prompt="v1")
    with pytest.raises(CriticLoopLimitError):
        rollout(env, agent.act, seed=0, on_reset=lambda i: agent.reset(seed=0, info=i))
    (rec,) = agent.log  # the first cycle, logged before it raised
    assert rec.verdicts == ["revise", "revise", "escalate"] and rec.target is None
    for reply in rec.replies:  # what the Critic refused: an x_B target at or above y_D's
        p = parse_proposal(reply)
        assert p.x_B_target >= p.y_D_target, reply
