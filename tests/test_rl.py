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
