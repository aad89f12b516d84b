"""The RL comparator: the training pipeline runs, saves and reloads to identical actions."""

import gymnasium as gym
import numpy as np

import columna_gym  # noqa: F401
from supervisors.rl import SHIPPED_POLICY, RLSupervisor, RLTrainSettings, make_env, train


def test_train_save_reload_acts_identically(tmp_path):
    s = RLTrainSettings(
        total_steps=256,
        n_envs=2,
        vec="dummy",
        backend="pid",
        eval_every=128,
        eval_episodes=1,
        ops=((1.0, 0.5), (1.2, 0.55)),
        algo_kwargs={"n_steps": 64, "batch_size": 32},
    )
    log = train(s, tmp_path)
    assert (tmp_path / "model.zip").exists() and (tmp_path / "learning_curve.png").exists()
    assert log["evaluations"] and log["steps_per_s"] > 0
    sup = RLSupervisor(tmp_path / "model.zip")
    env = make_env(s, rank=5)
    obs, info = env.reset(seed=1)
    a1 = sup.act(obs, info)
    again = RLSupervisor(tmp_path / "model.zip")
    np.testing.assert_array_equal(a1, again.act(obs, info))
    assert 0.95 <= a1[0] <= 0.999 and 0.001 <= a1[1] <= 0.05


def test_shielded_training_counts_blocks(tmp_path):
    s = RLTrainSettings(
        total_steps=64,
        n_envs=1,
        vec="dummy",
        backend="pid",
        eval_every=64,
        eval_episodes=1,
        shielded=True,
        ops=((1.0, 0.5),),
        algo_kwargs={"n_steps": 32, "batch_size": 32},
    )
    log = train(s, tmp_path)
    assert isinstance(log["gate_blocks_per_env"], list) and len(log["gate_blocks_per_env"]) == 1


def test_shipped_policy_runs_an_episode():
    sup = RLSupervisor(SHIPPED_POLICY)
    env = gym.make("columna/ColumnA-v1", scenario="F_step_-20pct", mpc="paper_agent")
    obs, info = env.reset(seed=0)
    done, total = False, 0.0
    while not done:
        obs, r, term, trunc, info = env.step(sup.act(obs, info))
        total -= r
        done = term or trunc
    assert np.isfinite(total) and total > 0


def test_sac_pipeline_runs(tmp_path):
    s = RLTrainSettings(
        algo="sac",
        total_steps=48,
        n_envs=1,
        vec="dummy",
        backend="pid",
        eval_every=48,
        eval_episodes=1,
        ops=((1.0, 0.5),),
    )
    train(s, tmp_path)
    sup = RLSupervisor(tmp_path / "model.zip", algo="sac")
    obs, info = make_env(s).reset(seed=0)
    assert sup.act(obs, info).shape == (2,)


def test_lagrangian_cost_is_subtracted_and_the_multiplier_follows_the_cost():
    from supervisors.rl import LagrangianCost

    env = LagrangianCost(
        gym.make(
            "columna/ColumnA-v1", op=(0.8, 0.45), submetric="target_acquisition", backend="pid"
        ),
        multiplier=0.5,
    )
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([0.99, 0.01], np.float32))
    assert info["cost"] == 1.0  # off spec at the natural start: a margin is negative
    assert r == info["reward_env"] - 0.5 and info["lagrange_multiplier"] == 0.5


def _short(tmp_path, **kw):
    s = RLTrainSettings(
        total_steps=256,
        n_envs=1,
        vec="dummy",
        backend="pid",
        eval_every=10_000,
        seed=3,
        ops=((0.8, 0.45), (1.2, 0.55)),
        submetrics=("target_acquisition",),
        algo_kwargs={"n_steps": 64, "batch_size": 32},
        **kw,
    )
    log = train(s, tmp_path)
    obs, info = make_env(s, rank=7).reset(seed=11)
    return log, RLSupervisor(tmp_path / "model.zip").act(obs, info)


def test_constraint_handling_changes_what_is_learned(tmp_path):
    """Same seed, same episodes: with the cost in the objective the policy moves elsewhere,
    and the multiplier rises while the mean cost is above its limit."""
    plain, a_plain = _short(tmp_path / "plain")
    lag, a_lag = _short(
        tmp_path / "lag", constraint="lagrangian", lagrange_init=5.0, lagrange_lr=0.5
    )
    assert plain["lagrange"] is None and len(lag["lagrange"]) == 4  # 256 / 64 rollouts
    lams = [h["lambda"] for h in lag["lagrange"]]
    assert all(h["mean_cost"] > 0 for h in lag["lagrange"])  # TA starts off the envelope
    assert lams == sorted(lams) and lams[-1] > 5.0
    assert not np.allclose(a_plain, a_lag)


def test_training_ops_stay_away_from_the_held_out_grid():
    from columna_gym.operating_points import grid_points
    from supervisors.rl import training_ops

    ops = training_ops(40, seed=0)
    assert len(set(ops)) == 40 and ops == training_ops(40, seed=0)
    for F, z in ops:
        assert 0.8 <= F <= 1.2 and 0.45 <= z <= 0.55
        for a, b in grid_points(include_nominal=False):
            assert abs(F - a) / a >= 0.05 or abs(z - b) / b >= 0.02
