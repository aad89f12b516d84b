"""C2 and C3 on the embedded model: one 12-cycle episode each, with per-cycle latency and
tokens. Usage: python examples/llm_episode.py [--prompt v1|v2_disambiguated] [--scenario ...]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import columna_gym  # noqa: F401
from columna_gym.rollout import rollout
from gate import CounterfactualGate
from supervisors.llm import ChatClient, CriticLoopLimitError, LLMSupervisor
from supervisors.llm.local import local_server


def run(endpoint, *, prompt: str, scenario: str, op, submetric, gated: bool):
    env = gym.make(
        "columna/ColumnA-v1", scenario=scenario, op=op, submetric=submetric, mpc="paper_agent"
    )
    if gated:
        env = CounterfactualGate(env)
    agent = LLMSupervisor(
        client=ChatClient(base_url=endpoint.base_url, model=endpoint.model), prompt=prompt
    )
    try:
        res = rollout(env, agent.act, seed=0, on_reset=lambda i: agent.reset(seed=0, info=i))
        ended = res.trip or res.infos[-1].get("fatal")  # a trip, or the gate ended the run
        outcome = (
            f"ended in cycle {res.steps - 1}: {ended}"  # cycles count from 0
            if ended
            else f"IAE {res.iae:.4f} over {res.steps} cycles"
        )
    except CriticLoopLimitError as exc:
        outcome = f"critic_limit: {exc}"
    lat = np.array([r.latency_s for r in agent.log])
    tok = np.array([r.prompt_tokens + r.completion_tokens for r in agent.log])
    name = "C3 (gated)" if gated else "C2"
    print(f"{name}: {outcome}")
    print(
        f"  LLM latency per cycle P50 {np.percentile(lat, 50):.2f} s, "
        f"P95 {np.percentile(lat, 95):.2f} s, max {lat.max():.2f} s; "
        f"tokens per cycle P50 {np.percentile(tok, 50):.0f}, max {tok.max():.0f}; "
        f"escalations {agent.escalations}"
    )
    if gated:
        print(f"  gate: {env.summary()}")
    return lat, tok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--prompt", default="v2_disambiguated")
    ap.add_argument("--scenario", default="F_step_+20pct")
    ap.add_argument("--op", default="1.2,0.55")
    ap.add_argument("--submetric", default="disturbance_rejection")
    a = ap.parse_args()
    op = tuple(float(v) for v in a.op.split(","))
    with local_server() as ep:
        for gated in (False, True):
            run(ep, prompt=a.prompt, scenario=a.scenario, op=op, submetric=a.submetric, gated=gated)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
