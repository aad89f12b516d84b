"""The LLM supervisor against the real embedded model (llama.cpp + SmolLM2-135M), and a
replay of the recorded run with no server at all."""

import concurrent.futures as cf

import gymnasium as gym
import numpy as np
import pytest

import columna_gym  # noqa: F401
from columna_gym.rollout import rollout
from gate import CounterfactualGate
from supervisors.llm import Cassette, ChatClient, LLMSupervisor
from supervisors.llm.local import local_server

CYCLES = 3


# the heavy modules one at a time (pytest -n 2 --dist loadgroup): two llama.cpp servers, or a
# server beside a Ray cluster, on two cores slow each other down several-fold
pytestmark = pytest.mark.xdist_group("heavy")


@pytest.fixture(scope="module")
def endpoint():
    with local_server(threads=1) as ep:  # one thread: no OpenMP spinning beside the
        yield ep  # other test worker


def _episode(client, *, gated=False, scenario="F_step_-20pct", prompt="v2_disambiguated"):
    env = gym.make(
        "columna/ColumnA-v1", scenario=scenario, mpc="paper_agent", horizon_min=5.0 * CYCLES
    )
    if gated:
        env = CounterfactualGate(env)
    agent = LLMSupervisor(client=client, prompt=prompt)
    res = rollout(env, agent.act, seed=0, on_reset=lambda i: agent.reset(seed=0, info=i))
    return res, agent, env


def test_c2_episode_against_the_local_server_then_replayed(endpoint, tmp_path):
    path = tmp_path / "cassette.jsonl"
    live = ChatClient(
        base_url=endpoint.base_url, model=endpoint.model, cassette=Cassette(path, mode="record")
    )
    res, agent, _ = _episode(live)
    assert res.steps == CYCLES and len(agent.log) == CYCLES
    rec = agent.log[0]
    assert rec.prompt_tokens > 50 and rec.completion_tokens > 5 and rec.latency_s > 0
    assert all(v in ("accept", "revise", "escalate") for r in agent.log for v in r.verdicts)

    # replay: no server (a closed port), byte-identical replies, the same trajectory
    dead = ChatClient(
        base_url="http://127.0.0.1:9/v1",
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
    assert all(d.verdict in ("admit", "block", "fatal") for d in env.decisions)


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
    from supervisors.llm import CriticLoopLimitError

    client = ChatClient(base_url=endpoint.base_url, model=endpoint.model)
    with pytest.raises(CriticLoopLimitError):
        _episode(client, prompt="v1")
