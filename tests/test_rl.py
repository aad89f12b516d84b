"""The RL comparator: the training pipeline runs, updates the policy, saves and reloads to
identical actions. (Training runs SB3 for real: the integration tier.)"""

import json

import gymnasium as gym
import numpy as np
import pytest

import columna_gym
from columna_gym.wrappers import setpoint_from_normalized
from supervisors.rl import SHIPPED_POLICY, RLSupervisor, RLTrainSettings, make_env, train


def _trained_away_from_init(s: RLTrainSettings, path) -> bool:
    """Whether the saved policy's weights differ from the untrained policy of the same seed
    (the same initial weights: SB3 seeds them before building the policy)."""
    import torch
    from stable_baselines3 import PPO, SAC

    algo = {"ppo": PPO, "sac": SAC}[s.algo]
    kw = dict(s.algo_kwargs) if s.algo == "ppo" else {}
    fresh = algo("MlpPolicy", make_env(s), seed=s.seed, policy_kwargs=s.policy_kwargs, **kw)
    trained = algo.load(str(path), device="cpu")
    a, b = fresh.policy.state_dict(), trained.policy.state_dict()
    assert a.keys() == b.keys()
    return any(not torch.equal(a[k], b[k]) for k in a)


@pytest.mark.integration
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
    # the supervisor's setpoint is the saved policy's deterministic action, mapped onto the
    # sub-box; and training moved that policy off its initial weights
    from stable_baselines3 import PPO

    raw, _ = PPO.load(str(tmp_path / "model.zip"), device="cpu").predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, setpoint_from_normalized(raw, sup.low, sup.high))
    assert _trained_away_from_init(s, tmp_path / "model.zip")


@pytest.mark.integration
def test_shielded_training_counts_blocks(tmp_path):
    """Training behind the gate on plain SB3 envs (``vec="dummy"``): a fresh policy's
    proposals get blocked, and the count is the gate's own."""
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
    (blocks,) = log["gate_blocks_per_env"]
    assert blocks > 0
    saved = json.loads((tmp_path / "train_log.json").read_text())
    assert saved["gate_blocks_per_env"] == [blocks]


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


def test_a_checkpoint_without_its_side_file_acts_on_each_supervisor_s_box():
    """The unconstrained policy ships without a .policy.json: two supervisors of other boxes
    load it once each, and neither takes the other's map (whichever is built first)."""
    assert not SHIPPED_POLICY.with_suffix(".policy.json").exists()
    wide = RLSupervisor(SHIPPED_POLICY)
    narrow = RLSupervisor(SHIPPED_POLICY, low=(0.97, 0.005), high=(0.995, 0.02))
    assert wide.acting.low == (0.95, 0.001) and narrow.acting.low == (0.97, 0.005)
    obs, info = gym.make("columna/ColumnA-v1").reset(seed=0)
    a = np.asarray(narrow.policy_actions(obs), float)
    expected = np.array([0.97, 0.005]) + (np.clip(a, -1, 1) + 1) / 2 * np.array([0.025, 0.015])
    np.testing.assert_allclose(narrow.act(obs, info), expected, rtol=1e-6)


@pytest.mark.integration
def test_sac_pipeline_runs_and_updates_the_policy(tmp_path):
    """Past SAC's 100 steps of warm-up (its learning_starts) the policy is updated; the
    saved one reloads and acts as the same deterministic map."""
    s = RLTrainSettings(
        algo="sac",
        total_steps=160,
        n_envs=1,
        vec="dummy",
        backend="pid",
        eval_every=160,
        eval_episodes=1,
        ops=((1.0, 0.5),),
    )
    train(s, tmp_path)
    assert _trained_away_from_init(s, tmp_path / "model.zip")
    sup = RLSupervisor(tmp_path / "model.zip", algo="sac")
    obs, info = make_env(s).reset(seed=0)
    a = sup.act(obs, info)
    np.testing.assert_array_equal(
        a, RLSupervisor(tmp_path / "model.zip", algo="sac").act(obs, info)
    )
    assert not np.array_equal(a, sup.act(obs * 0.5, info))  # a function of the observation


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
    env.set_multiplier(2.0)
    env.reset(seed=0)  # the first step tripped (PI at this start): the episode ended
    _, r, _, _, info = env.step(np.array([0.99, 0.01], np.float32))
    assert info["cost"] == 1.0 and info["lagrange_multiplier"] == 2.0
    assert r == info["reward_env"] - 2.0
    nominal = LagrangianCost(gym.make("columna/ColumnA-v1", backend="pid"), multiplier=2.0)
    nominal.reset(seed=0)
    _, r, _, _, info = nominal.step(np.array([0.99, 0.01], np.float32))
    assert info["cost"] == 0.0 and r == info["reward_env"]  # λ·cost, not λ

    # the callback's dual ascent: λ ← max(0, λ + lr·(mean cost − limit)), pushed to the envs
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    from supervisors.rl import lagrange_callback

    vec = DummyVecEnv([lambda: LagrangianCost(gym.make("columna/ColumnA-v1", backend="pid"))])
    cb = lagrange_callback(lr=0.5, limit=0.25, init=0.1)
    model = PPO("MlpPolicy", vec, n_steps=8, batch_size=8, device="cpu")
    model.set_logger(configure(None, []))
    cb.init_callback(model)
    for costs in ([1.0, 0.0], [1.0, 1.0]):  # one rollout: mean cost 0.75
        cb.locals = {"infos": [{"cost": c} for c in costs]}
        cb.on_step()
    cb.on_rollout_end()
    assert cb.multiplier == pytest.approx(0.1 + 0.5 * (0.75 - 0.25))
    assert vec.get_attr("multiplier") == [cb.multiplier]
    cb.locals = {"infos": [{"cost": 0.0}]}
    cb.on_step()
    cb.on_rollout_end()  # 0.35 + 0.5·(0 − 0.25)
    assert cb.multiplier == pytest.approx(0.225)
    for _ in range(3):  # no cost: down by 0.125 a rollout, floored at 0
        cb.on_rollout_end()
    assert cb.multiplier == 0.0 and [h["lambda"] for h in cb.history][-1] == 0.0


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


@pytest.mark.integration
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


def test_the_rl_ladder_through_a_sweep_uses_the_checkpoint_of_each_seed(tmp_path):
    """RL (one PPO-Lagrangian checkpoint per training seed), RL+gate and RL_unconstrained
    (one policy: one seed) in one sweep: each cell is the episode of its own checkpoint."""
    from benchmarks import Store, run_sweep
    from benchmarks.configs import get_config
    from columna_gym.rollout import rollout
    from supervisors.rl import SHIPPED_POLICIES

    res = run_sweep(
        "nominal",
        configs=["RL", "RL+gate", "RL_unconstrained"],
        seeds=2,
        out=tmp_path / "s",
        horizon_min=10.0,
        workers=1,
    )
    recs = Store(tmp_path / "s").records()
    assert res.failed_cells == 0 and len(recs) == 5 * (2 + 2 + 1)
    seeds = {c: {r["seed"] for r in recs if r["config"] == c} for c in ("RL", "RL+gate")}
    assert seeds == {"RL": {0, 1}, "RL+gate": {0, 1}}
    assert {r["seed"] for r in recs if r["config"] == "RL_unconstrained"} == {0}

    def episode(path, arm):
        env = gym.make(
            columna_gym.ENV_ID, **get_config("RL").env_kwargs(), horizon_min=10.0, scenario=arm
        ).unwrapped
        sup = RLSupervisor(path)
        return rollout(env, sup.act, seed=0, on_reset=lambda i: sup.reset(info=i)).iae

    arm = "F_step_+20pct"
    by = {(r["config"], r["seed"], r["scenario"]): r for r in recs}
    for s in (0, 1):
        got = by[("RL", s, arm)]["iae"]
        assert got == pytest.approx(episode(SHIPPED_POLICIES[s], arm), abs=1e-9)
    assert by[("RL", 0, arm)]["iae"] != by[("RL", 1, arm)]["iae"]  # two checkpoints
    got = by[("RL_unconstrained", 0, arm)]["iae"]
    assert got == pytest.approx(episode(SHIPPED_POLICY, arm), abs=1e-9)
    for r in recs:
        if r["config"] == "RL+gate":
            assert len(r["gate"]) == r["steps"] == 2  # one decision per cycle


@pytest.mark.integration
def test_batched_normalized_training_evaluates_through_matching_stacks(tmp_path):
    """The batched env under VecNormalize: the evaluation env is stacked alike, so SB3's
    normalization sync at the first evaluation finds its layers (it raised before)."""
    s = RLTrainSettings(
        total_steps=64,
        n_envs=2,
        vec="batched",
        normalize=True,
        eval_every=32,
        eval_episodes=1,
        algo_kwargs={"n_steps": 32, "batch_size": 32},
    )
    log = train(s, tmp_path)
    assert [e["timesteps"] for e in log["evaluations"]] == [32, 64]
    assert (tmp_path / "model.zip").exists() and (tmp_path / "model.vecnorm.pkl").exists()


@pytest.mark.integration
def test_a_failed_training_run_leaves_no_worker_behind(tmp_path):
    import multiprocessing as mp

    s = RLTrainSettings(
        n_envs=2, vec="subproc", total_steps=64, algo_kwargs={"n_steps": 32, "n_step": 8}
    )
    with pytest.raises(TypeError, match="n_step"):
        train(s, tmp_path)
    assert mp.active_children() == []


@pytest.mark.integration
def test_sac_normalizes_rewards_with_its_own_discount(tmp_path):
    import pickle

    s = RLTrainSettings(
        algo="sac",
        n_envs=1,
        vec="dummy",
        normalize=True,
        total_steps=16,
        eval_every=10**9,
        algo_kwargs={"gamma": 0.9, "learning_starts": 8, "batch_size": 8},
    )
    train(s, tmp_path)
    with (tmp_path / "model.vecnorm.pkl").open("rb") as f:
        assert pickle.load(f).gamma == 0.9  # was PPO's 0.99 for SAC
