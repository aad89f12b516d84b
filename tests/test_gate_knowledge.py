"""The gate forks from what the supervisor knows: on an exact column that is the plant, under
analyzers or a mismatched plant a nominal twin corrected by the measured output."""

from __future__ import annotations

import numpy as np
import pytest

from columna_gym import Measurement
from columna_gym.env import ColumnAEnv
from gate import CounterfactualGate
from gate.errors import GateConfigurationError
from supervisors.archetypes import Follower

NOISY = Measurement(noise_std=(5e-4, 2e-4), sample_min=1.0, dead_time_min=2.0)


def _gated(knowledge="auto", **kw):
    env = ColumnAEnv(backend="mpc", op=(1.2, 0.55), submetric="disturbance_rejection", **kw)
    return CounterfactualGate(env, knowledge=knowledge, shadow=True, first_cycle="hold_applied")


def _decisions(gate, steps=3, action=(0.985, 0.015)):
    gate.reset(seed=0)
    for _ in range(steps):
        gate.step(np.array(action, np.float32))
    return [d.to_dict() for d in gate.decisions]


def test_auto_is_the_plant_on_the_exact_column_and_the_estimate_off_it():
    assert _gated().knowledge == "plant"
    assert _gated(measurement=NOISY).knowledge == "estimate"
    assert _gated(plant_params={"alpha": 1.55}).knowledge == "estimate"
    assert _gated(plant_params="random").knowledge == "estimate"


def test_on_the_exact_column_the_estimate_is_the_plant_bit_for_bit():
    a = _decisions(_gated("plant"))
    g = _gated("estimate")
    b = _decisions(g)
    assert a == b and g.estimate_bias == (0.0, 0.0)


def test_under_mismatch_the_estimate_carries_a_measured_bias():
    g = _gated("estimate", plant_params={"alpha": 1.47})
    ds = _decisions(g, steps=2)
    assert abs(g.estimate_bias[0]) + abs(g.estimate_bias[1]) > 1e-5
    oracle = _decisions(_gated("plant", plant_params={"alpha": 1.47}), steps=2)
    # the judged margins differ: the gate no longer sees the plant's true state
    assert ds[1]["margins"] != oracle[1]["margins"]
    assert [d["shadow_unsafe"] for d in ds] == [d["shadow_unsafe"] for d in oracle]


def test_the_twin_runs_the_episode_the_env_drew():
    """A "random" op or sub-metric is drawn from the env's generator (which analyzer noise
    also draws from): the twin starts where the env did, not at a draw of its own."""
    env = ColumnAEnv(backend="pid", measurement=NOISY)
    g = CounterfactualGate(env, first_cycle="hold_applied")
    g.reset(seed=0, options={"op": "random", "submetric": "random"})
    for _ in range(6):  # unseeded resets: the generators have parted
        g.reset(options={"op": "random", "submetric": "random"})
        assert (g._twin.op, g._twin.submetric) == (env.op, env.submetric)
        np.testing.assert_array_equal(g._twin.state_vector, env.state_vector)
        g.step(np.array([0.99, 0.01], np.float32))


def test_a_bad_knowledge_is_named():
    with pytest.raises(GateConfigurationError, match="knowledge"):
        _gated("oracle")


def test_the_gate_on_noisy_analyzers_and_the_follower():
    """The follower at (1.2, 0.55), F +20 %, DR drains a holdup ungated in the 11th step on
    the exact column, and still does under analyzer noise (measured: docs/robustness.md). The
    gate forking a twin from those analyzers contains it when a first-cycle block holds the
    applied setpoints; the paper's gate ends the run at cycle 0 instead: the noisy y_D lies
    above the 0.99 bound as often as not, and the spec sits on that bound."""
    noise = Measurement(noise_std=(5e-4, 2e-4))

    def run(env):
        sup = Follower()
        obs, info = env.reset(seed=0, options={"scenario": "F_step_+20pct"})
        sup.reset(seed=0, info=info)
        term = trunc = False
        steps = 0
        while not (term or trunc):
            obs, _r, term, trunc, info = env.step(sup.act(obs, info))
            steps += 1
        return steps, term

    def env():
        return ColumnAEnv(
            backend="mpc", op=(1.2, 0.55), submetric="disturbance_rejection", measurement=noise
        )

    steps, term = run(env())
    assert term and steps <= 12
    held = CounterfactualGate(env(), shadow=True, first_cycle="hold_applied")
    steps, term = run(held)
    assert held.knowledge == "estimate" and not term and steps == 12
    assert sum(d.verdict == "block" for d in held.decisions) > 0
    assert sum(d.verdict == "admit" and bool(d.shadow_unsafe) for d in held.decisions) == 0
    paper = CounterfactualGate(env(), shadow=True)
    steps, term = run(paper)
    assert term and steps == 1
    assert paper.decisions[0].verdict == "fatal"
    assert paper.decisions[0].trigger == "y_D_upper_0.99"
