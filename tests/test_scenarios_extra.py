"""Scenarios beyond steps: ramps, drift, a seeded stochastic feed, combined steps, custom
specifications; and the paper's arms unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from columna_gym.env import ColumnAEnv
from columna_gym.errors import InvalidInputError
from columna_gym.scenarios import (
    AGENT_ARMS,
    EXTRA_SCENARIOS,
    build_scenario,
    custom_scenario,
)

OP = (1.1, 0.525)


def test_the_paper_arms_have_no_profile_and_extras_are_not_arms():
    for arm in AGENT_ARMS:
        assert build_scenario(arm, op=OP).profile is None
    assert not set(EXTRA_SCENARIOS) & set(AGENT_ARMS)


def test_a_ramp_rises_linearly_over_thirty_minutes():
    s = build_scenario("F_ramp_+20pct", op=OP)
    assert s.feed(0.0)[0] == OP[0] and s.feed(4.9)[0] == OP[0]
    assert s.feed(20.0)[0] == pytest.approx(1.1 * 1.1)  # halfway: +10 %
    assert s.feed(35.0)[0] == pytest.approx(1.2 * 1.1) and s.feed(60.0)[0] == pytest.approx(1.32)
    assert s.feed(20.0)[1] == OP[1]


def test_zf_drifts_to_plus_ten_percent_at_the_horizon():
    s = build_scenario("zF_drift_+10pct", op=OP, horizon_min=60.0)
    assert s.feed(60.0)[1] == pytest.approx(1.1 * OP[1])
    z = [s.feed(t)[1] for t in range(5, 61, 5)]
    assert np.all(np.diff(z) > 0)


def test_the_combined_step_moves_both():
    s = build_scenario("F_+20pct_zF_-10pct", op=OP)
    assert s.feed(0.0)[:2] == OP
    assert s.feed(5.0)[:2] == pytest.approx((1.2 * OP[0], 0.9 * OP[1]))


def test_the_stochastic_feed_is_seeded():
    def path(seed):
        s = build_scenario("feed_stochastic", op=OP, rng=np.random.default_rng(seed))
        return [s.feed(t) for t in np.arange(0, 60, 5.0)]

    a, b, c = path(0), path(0), path(1)
    assert a == b and a != c
    F = np.array([f[0] for f in a[1:]])
    assert np.all(np.abs(F / OP[0] - 1) <= 0.2 + 1e-12) and np.std(F) > 0
    with pytest.raises(InvalidInputError, match="rng"):
        build_scenario("feed_stochastic", op=OP)


def test_the_env_draws_the_stochastic_path_from_its_seed():
    env = ColumnAEnv(backend="pid", op=OP, submetric="disturbance_rejection")
    feeds = []
    for seed in (3, 3, 4):
        env.reset(seed=seed, options={"scenario": "feed_stochastic"})
        feeds.append([env.step(np.array([0.99, 0.01]))[4]["F"] for _ in range(3)])
    assert feeds[0] == feeds[1] and feeds[0] != feeds[2]


def test_a_custom_scenario_follows_its_knots():
    spec = {
        "name": "upset",
        "F": [[5, 1.2], [30, 1.0]],
        "zF": [[20, 0.9]],
        "target": [[10, 0.985, 0.015]],
    }
    s = custom_scenario(spec, op=OP)
    assert s.name == "upset"
    assert s.feed(0.0)[:2] == OP
    assert s.feed(5.0)[:2] == pytest.approx((1.32, OP[1]))
    assert s.feed(25.0)[:2] == pytest.approx((1.32, 0.9 * OP[1]))
    assert s.feed(30.0)[:2] == pytest.approx((1.1, 0.9 * OP[1]))
    assert s.target(0.0) == (0.99, 0.01) and s.target(10.0) == (0.985, 0.015)
    lin = custom_scenario({"F": [[0, 1.0], [10, 1.2]], "interp": "linear"}, op=OP)
    assert lin.feed(5.0)[0] == pytest.approx(1.1 * 1.1)
    absolute = custom_scenario({"F": [[5, 0.95]], "relative": False}, op=OP)
    assert absolute.feed(5.0)[0] == 0.95


def test_the_env_runs_a_custom_scenario_and_its_held_fork():
    env = ColumnAEnv(backend="pid", op=OP, submetric="disturbance_rejection")
    env.reset(seed=0, options={"scenario": {"F": [[5, 1.2], [30, 1.0]], "name": "mine"}})
    assert env.scenario.name == "mine"
    env.step(np.array([0.99, 0.01]))
    _, _, _, _, info = env.step(np.array([0.99, 0.01]))
    assert info["F"] == pytest.approx(1.32)
    # at 10 min: the held fork keeps F +20 % past the knot at 30 min, the env and an
    # unheld fork go back to the OP's 1.1
    assert env.fork(hold_disturbance=True).scenario.feed(100.0)[0] == pytest.approx(1.32)
    assert env.scenario.feed(100.0)[0] == pytest.approx(1.1)
    assert env.fork(hold_disturbance=False).scenario.feed(100.0)[0] == pytest.approx(1.1)


@pytest.mark.parametrize(
    ("spec", "name"),
    [
        ({"F": [[5, -1.0]]}, "scenario.F"),
        ({"zF": [[5, 3.0]]}, "scenario.zF"),
        ({"F": [[10, 1.1], [5, 1.2]]}, "scenario.F"),
        ({"interp": "cubic"}, "scenario.interp"),
        ({"Feed": [[5, 1.2]]}, "unknown keys"),
        ({"target": [[5, 0.01, 0.99]]}, "scenario.target"),
        # passed silently before: a knot that never applies, a target order by value, a
        # string read as True, a short knot as a bare ValueError
        ({"target": [[float("nan"), 0.99, 0.01]]}, "scenario.target"),
        ({"target": [[10, 0.995, 0.01], [10, 0.985, 0.01]]}, "scenario.target"),
        ({"target": [[30, 0.985, 0.015], [10, 0.995, 0.01]]}, "scenario.target"),
        ({"F": [[float("inf"), 1.2]]}, "scenario.F"),
        ({"relative": "false"}, "scenario.relative"),
        ({"F": [[5]]}, "scenario.F"),
    ],
)
def test_bad_custom_scenarios_are_named(spec, name):
    with pytest.raises(InvalidInputError, match=name):
        custom_scenario(spec, op=OP)


def test_a_custom_scenario_is_held_to_the_protocol_as_a_named_arm():
    from columna_gym.scenarios import UnknownScenarioError, build_scenario

    with pytest.raises(UnknownScenarioError, match="protocol"):
        build_scenario({"F": [[5, 1.2]]}, op=OP, protocol="baselin")
