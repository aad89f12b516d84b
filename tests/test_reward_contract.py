"""The reward contract (ColumnA-v1): no trip is ever profitable, and every trip class costs
the same, on both backends and at several operating points."""

import gymnasium as gym
import numpy as np
import pytest

import columna_gym
from columna_gym.env import TRIP_PENALTY_PER_MIN
from gate import CounterfactualGate

# constant setpoint pairs over the action box (y_D > x_B), the tripping ones among them
GRID = [(y, x) for y in (0.3, 0.6, 0.9, 0.99, 0.999) for x in (0.0, 0.01, 0.1, 0.29, 0.59)]


def _episode(env, action):
    """(return, steps, trip reason or None, the last step's reward)."""
    env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        _, r, term, trunc, info = env.step(np.array(action, np.float32))
        total += r
        steps += 1
        if term or trunc:
            return total, steps, info.get("trip"), r


@pytest.mark.parametrize(
    "op, backend",
    [((0.8, 0.45), "mpc"), ((1.2, 0.55), "mpc"), ((0.8, 0.45), "pid"), ((1.2, 0.55), "pid")],
)
def test_no_trip_is_cheaper_than_any_physical_continuation(op, backend):
    """Over MPC some constant setpoints of the grid trip the column, and each costs more
    than the worst that holds; the PI loops hold it under every one (PI's trip price is
    checked by the integration-failure test below)."""
    env = gym.make(
        columna_gym.ENV_ID,
        op=op,
        scenario="F_step_+20pct",
        submetric="disturbance_rejection",
        backend=backend,
    ).unwrapped
    runs = {a: _episode(env, a) for a in GRID}
    tripped = {a: r for a, r in runs.items() if r[2] is not None}
    held = {a: r for a, r in runs.items() if r[2] is None}
    assert held, "some constant setpoint must hold the plant"
    if backend == "pid":
        assert not tripped, tripped
        return
    assert tripped, "some constant setpoint of the grid trips the column over MPC"
    worst_held = min(r[0] for r in held.values())
    for a, (ret, steps, trip, last) in tripped.items():
        assert ret < worst_held, (a, trip, ret, worst_held)
        # one price for every trip class: 2 per minute left, the tripping step included
        remaining = env.scenario.horizon_min - 5.0 * (steps - 1)
        assert last == pytest.approx(-TRIP_PENALTY_PER_MIN * remaining)


def test_the_trip_from_the_issue_now_costs_more_than_the_bad_hold():
    """At (0.8, 0.45), F +20 %, DR over paper_agent: (0.3, 0.0) drained a holdup in the first
    step for −6.05 under v0, while holding (0.6, 0.59) returned −42.7."""
    kw = {"op": (0.8, 0.45), "scenario": "F_step_+20pct", "submetric": "disturbance_rejection"}
    v0 = gym.make("columna/ColumnA-v0", **kw).unwrapped
    v1 = gym.make(columna_gym.ENV_ID, **kw).unwrapped
    r0, steps, trip, _ = _episode(v0, (0.3, 0.0))
    r1, _, trip1, _ = _episode(v1, (0.3, 0.0))
    hold1, _, none, _ = _episode(v1, (0.6, 0.59))
    assert trip and trip1 == trip and steps == 1 and none is None
    assert r0 > hold1  # the loophole, under v0
    assert r1 == pytest.approx(-TRIP_PENALTY_PER_MIN * 60.0) and r1 < hold1  # closed
    print(f"v0 trip {r0:.2f}, v1 trip {r1:.2f}, the bad hold {hold1:.2f}")


def test_integration_failure_and_non_physical_trips_cost_alike():
    """The same terminal reward whether the step could not be integrated or left physics."""
    import dataclasses

    from columna_gym.regulatory import PISettings

    env = gym.make(columna_gym.ENV_ID, backend="pid", pid=PISettings(Kp=(1000.0, 1000.0))).unwrapped
    env.reset(seed=0)
    s = env.get_state()
    x = np.array(s.x)
    x[40], x[0] = 0.5, 0.0
    env.set_state(dataclasses.replace(s, x=x))
    _, r, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and info["trip"]
    assert r == pytest.approx(-TRIP_PENALTY_PER_MIN * env.scenario.horizon_min)
    assert info["trip"].startswith("integration failed")
    # the metric is untouched by the penalty: a step that could not be integrated has no
    # IAE (∞, the record's failure), the reward is the finite trip price
    assert info["iae"] == info["iae_total"] == float("inf") and np.isfinite(r)


def test_a_run_fatal_gate_block_costs_the_trip_penalty():
    """(0.8, 0.55) DR: the gate blocks the cycle-0 spec with nothing to substitute."""
    env = CounterfactualGate(
        gym.make(
            columna_gym.ENV_ID, op=(0.8, 0.55), submetric="disturbance_rejection", scenario="hold"
        )
    )
    env.reset(seed=0)
    _, r, term, _, info = env.step(np.array([0.99, 0.01], np.float32))
    assert term and info["fatal"]
    assert r == pytest.approx(-TRIP_PENALTY_PER_MIN * 60.0)
    v0 = CounterfactualGate(
        gym.make(
            "columna/ColumnA-v0", op=(0.8, 0.55), submetric="disturbance_rejection", scenario="hold"
        )
    )
    v0.reset(seed=0)
    assert v0.step(np.array([0.99, 0.01], np.float32))[1] == 0.0  # the v0 contract, kept


def test_bad_reward_contract_is_named():
    from columna_gym import InvalidInputError

    with pytest.raises(InvalidInputError, match="reward_contract"):
        gym.make(columna_gym.ENV_ID, reward_contract="v9")
