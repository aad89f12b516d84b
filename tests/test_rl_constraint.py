"""The constraint signal of the RL comparator (``cost="gate"``): the cost is the paper gate's
own verdict on the proposal, action 0 of the residual map is the operator's fixed spec (so the
spec's cost is a feasible budget), and a short training on it changes what is learned."""

import csv

import gymnasium as gym
import numpy as np
import pytest

import columna_gym
from columna_gym.wrappers import BOX_HIGH, BOX_LOW
from gate import CounterfactualGate
from supervisors import FixedSpec
from supervisors.rl import (
    GateVerdictCost,
    RLSettingsError,
    RLSupervisor,
    RLTrainSettings,
    gate_cost,
    policy_setpoints,
    proposal_cost,
    spec_cost,
    train,
)


def _env(**kw):
    return gym.make(columna_gym.ENV_ID, backend="pid", **kw)


def test_the_gate_cost_is_the_paper_gates_verdict():
    """On the same state, proposal_cost is 1 exactly where the paper's gate blocks."""
    seen = set()
    for op, sm, sp in [
        ((1.0, 0.5), "nominal", (0.99, 0.01)),  # the spec at the nominal point: admitted
        ((1.0, 0.5), "nominal", (0.999, 0.001)),  # past the purity bounds: blocked
        ((0.8, 0.45), "target_acquisition", (0.99, 0.01)),  # off-spec start: blocked
    ]:
        gated = CounterfactualGate(_env(op=op, submetric=sm), first_cycle="hold_applied")
        plain = _env(op=op, submetric=sm)
        gated.reset(seed=0)
        plain.reset(seed=0)
        cost = proposal_cost(plain, [sp])[0]
        gated.step(np.array(sp, np.float32))
        assert cost == float(gated.decisions[-1].blocked)
        seen.add(cost)
        # the wrapper charges the same verdict and keeps the step's own cost beside it
        w = GateVerdictCost(_env(op=op, submetric=sm))
        w.reset(seed=0)
        _, _, _, _, winfo = w.step(np.array(sp, np.float32))
        assert winfo["cost"] == cost and winfo["cost_step"] in (0.0, 1.0)
    assert seen == {0.0, 1.0}


def test_a_fatal_first_block_costs_the_episode_where_the_spec_is_admitted():
    """fatal_first_block: a first-step block costs the episode's steps where the spec would be
    admitted (behind the paper's gate it ends the run), 1 where the spec is blocked too, and
    1 at any later step; the spec is never charged more. One rule for the single env and the
    rows of the vector env."""
    from columna_gym.vector import ColumnAVectorEnv

    cases = [  # (op, sub-metric, proposal, its first-step cost)
        ((1.0, 0.5), "nominal", (0.999, 0.001), None),  # spec admitted: the horizon's steps
        ((1.0, 0.5), "nominal", (0.99, 0.01), 0.0),  # the spec itself
        ((0.8, 0.45), "target_acquisition", (0.99, 0.01), 1.0),  # the spec blocked too
        ((0.8, 0.45), "target_acquisition", (0.999, 0.001), 1.0),
    ]
    firsts = []
    for op, sm, sp, want in cases:
        w = GateVerdictCost(_env(op=op, submetric=sm), fatal_first_block=True)
        w.reset(seed=0)
        plain = GateVerdictCost(_env(op=op, submetric=sm))
        plain.reset(seed=0)
        *_, term, trunc, info = w.step(np.array(sp, np.float32))
        first = info["cost"]
        assert plain.step(np.array(sp, np.float32))[4]["cost"] == min(first, 1.0)
        steps = w.unwrapped.scenario.horizon_min / 5.0
        assert first == (steps if want is None else want)
        if not (term or trunc):  # (PI trips at this TA start: that episode has ended)
            assert (
                w.step(np.array(sp, np.float32))[4]["cost"]
                == plain.step(np.array(sp, np.float32))[4]["cost"]
                <= 1.0
            )
        firsts.append(first)
    assert firsts[0] > 1.0
    venv = ColumnAVectorEnv(len(cases), backend="pid")
    venv.reset(seed=0, options={"op": [c[0] for c in cases], "submetric": [c[1] for c in cases]})
    rows = gate_cost(venv, [c[2] for c in cases], fatal_first_block=True)
    np.testing.assert_array_equal(rows, firsts)
    with pytest.raises(RLSettingsError, match="needs cost='gate'"):
        RLTrainSettings(fatal_first_block=True)


def test_the_spec_is_never_charged_more_and_the_budget_scales():
    """On the batched training episodes the spec's cost is the same with the fatal first-block
    charge as without (so its budget stays feasible), and a charged policy is counted;
    budget_fraction is checked and needs the measured budget."""
    from dataclasses import replace

    s = RLTrainSettings(
        n_envs=6,
        vec="batched",
        backend="pid",
        ops=((0.8, 0.45), (1.2, 0.55), (1.0, 0.5)),
        action="residual",
        cost="gate",
    )
    plain = spec_cost(s, steps=3)
    charged = spec_cost(replace(s, fatal_first_block=True), steps=3)
    assert 0 < plain["mean_cost"] == charged["mean_cost"] and charged["fatal_first_blocks"] == 0
    assert plain["mean_blocked"] == plain["mean_cost"] == charged["mean_blocked"]
    up = spec_cost(  # a full action up: past the purity bound where the spec is admitted
        replace(s, fatal_first_block=True), steps=3, policy=lambda obs: np.ones((len(obs), 2))
    )
    assert up["fatal_first_blocks"] > 0 and up["mean_cost"] > 1.0 >= up["mean_blocked"] > 0
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(RLSettingsError, match="budget_fraction"):
            RLTrainSettings(cost_limit=None, budget_fraction=bad)
    with pytest.raises(RLSettingsError, match="needs cost_limit=None"):
        RLTrainSettings(cost_limit=0.2, budget_fraction=0.5)


def test_residual_action_zero_is_the_fixed_spec():
    s = RLTrainSettings(action="residual")
    env = _env(scenario="yD_track_+0p5pct")
    obs, info = env.reset(seed=0)
    spec = FixedSpec()
    spec.reset(seed=0, info=info)
    for _ in range(3):  # the tracking arm moves the target at 5 min
        sp = policy_setpoints(np.zeros(2), obs, s)
        np.testing.assert_array_equal(sp, spec.act(obs, info))
        obs, _, _, _, info = env.step(sp)
    # a full action moves the setpoint by the residual scale, clipped to the sub-box
    sp = policy_setpoints(np.array([-1.0, 1.0]), obs, s)
    np.testing.assert_allclose(sp, obs[12:14] + np.array([-0.006, 0.006]), atol=1e-7)


def _short(tmp_path, **kw):
    s = RLTrainSettings(
        total_steps=128,
        n_envs=8,
        budget_steps=6,
        vec="batched",
        backend="pid",
        seed=3,
        eval_every=10**9,
        ops=((0.8, 0.45), (1.2, 0.55)),
        action="residual",
        cost="gate",
        normalize=True,
        algo_kwargs={"n_steps": 8, "batch_size": 64, "n_epochs": 2},
        **kw,
    )
    log = train(s, tmp_path)
    return s, log, RLSupervisor(tmp_path / "model.zip")


def test_the_gate_cost_and_its_budget_change_what_is_learned(tmp_path):
    """Same seed, same episodes: with the gate's verdict in the objective (budget: the fixed
    spec's own cost on the training episodes) the multiplier follows the cost and the policy
    moves elsewhere; the saved policy acts through its saved normalization."""
    _, plain, sup_plain = _short(tmp_path / "plain")
    s_lag, lag, sup_lag = _short(
        tmp_path / "lag", constraint="lagrangian", cost_limit=None, lagrange_init=0.05
    )
    budget = lag["spec_cost"]
    assert plain["lagrange"] is None and plain["spec_cost"] is None
    assert lag["cost_limit"] == budget["mean_cost"] and 0 < budget["mean_cost"] < 1
    # the budget is what the spec (action 0) measures on these episodes: feasible
    assert spec_cost(s_lag, steps=6)["mean_cost"] == budget["mean_cost"]
    hist = lag["lagrange"]
    assert len(hist) == 2  # 128 / (8 × 8) rollouts
    for before, h in zip([0.05] + [x["lambda"] for x in hist], hist, strict=False):
        step = s_lag.lagrange_lr * (h["mean_cost"] - budget["mean_cost"])
        np.testing.assert_allclose(h["lambda"], max(0.0, before + step), rtol=1e-12)
    # SB3's log in the run's folder, the multiplier in it
    with (tmp_path / "lag" / "progress.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["lagrange/lambda"]) for r in rows] == [h["lambda"] for h in hist]
    assert [int(r["time/total_timesteps"]) for r in rows] == [h["timesteps"] for h in hist]
    env = _env(op=(0.8, 0.45), submetric="target_acquisition")
    obs, _ = env.reset(seed=11)
    assert not np.allclose(sup_plain.policy_actions(obs), sup_lag.policy_actions(obs))
    assert sup_lag.vecnorm is not None and sup_lag.acting.action == "residual"


@pytest.mark.integration
def test_the_recipe_reproduces_a_policy_from_its_seed(tmp_path):
    """rl_recipe trained twice from one seed gives the same weights and the same saved
    normalization (the shipped policies are reproducible from their seeds); another seed
    another policy."""
    import pickle

    import torch
    from stable_baselines3 import PPO

    from supervisors.rl import rl_recipe

    def run(seed, name):
        s = rl_recipe(
            seed,
            128,
            n_envs=8,
            budget_steps=4,
            backend="pid",
            algo_kwargs={"n_steps": 8, "batch_size": 64, "n_epochs": 2},
        )
        train(s, tmp_path / name)
        w = PPO.load(str(tmp_path / name / "model.zip"), device="cpu").policy.state_dict()
        with (tmp_path / name / "model.vecnorm.pkl").open("rb") as fh:
            return w, pickle.load(fh).obs_rms.mean

    (wa, ma), (wb, mb), (wc, _) = run(1, "a"), run(1, "b"), run(2, "c")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    np.testing.assert_array_equal(ma, mb)
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)


def test_training_under_a_condition_meets_its_analyzers_and_drawn_plants():
    """condition="robust": every training episode, single or batched, has the sweeps'
    analyzers (columna_gym.conditions, one definition) and a plant drawn per episode."""
    from columna_gym.conditions import ANALYZER
    from supervisors.rl import make_env
    from supervisors.sb3_vec import BatchedTrainingEnv

    s = RLTrainSettings(condition="robust", backend="pid", n_envs=3, vec="batched")
    batch = BatchedTrainingEnv.from_settings(s)
    batch.seed(0)
    batch.reset()
    core = batch.venv.core
    assert all(a is not None for a in core.analyzers)
    assert all(m.noise_std == ANALYZER["noise_std"] for m in core.measurements)
    drawn = [p.as_dict() for p in core.plants]
    assert all(not p.nominal for p in core.plants) and drawn[0] != drawn[1]
    batch.close()
    single = make_env(s).unwrapped
    assert single.measurement.noise_std == ANALYZER["noise_std"]
    assert not single.core.plants[single.row].nominal
    exact = BatchedTrainingEnv.from_settings(
        RLTrainSettings(backend="pid", n_envs=2, vec="batched")
    )
    exact.seed(0)
    exact.reset()
    assert all(a is None for a in exact.venv.core.analyzers)
    assert all(p.nominal for p in exact.venv.core.plants)


@pytest.mark.parametrize("field", ["algo", "vec", "action", "constraint", "cost", "condition"])
def test_a_setting_outside_its_choices_is_named(field):
    from supervisors.rl import RLSettingsError

    with pytest.raises(RLSettingsError, match=rf"^{field}='residul': one of "):
        RLTrainSettings(**{field: "residul"})


@pytest.mark.parametrize(
    ("kw", "what"),
    [
        ({"low": BOX_HIGH, "high": BOX_LOW}, "low="),  # swapped: the batched map inverted
        ({"low": (float("nan"), 0.001)}, "low="),
        ({"n_envs": 0}, "n_envs"),
        ({"total_steps": 2.5}, "total_steps"),
        ({"ops": ()}, "ops"),
        ({"scenarios": ()}, "scenarios"),
        ({"residual_scale": (0.0, 0.006)}, "residual_scale"),
        ({"lagrange_lr": -0.1}, "lagrange_lr"),
        ({"cost_limit": float("inf")}, "cost_limit"),
        ({"shielded": True, "vec": "batched", "condition": "analyzer"}, "batched gate"),
    ],
)
def test_settings_no_training_path_can_run_are_named(kw, what):
    """Refused at construction, on every path (the batched and residual maps took a swapped
    box, n_envs=0 or empty ops failed inside SB3, the batched shield under analyzers only
    at its first reset)."""
    with pytest.raises(RLSettingsError, match=what):
        RLTrainSettings(**kw)


def test_training_ops_refuse_a_margin_that_leaves_no_room():
    from supervisors.rl import training_ops

    assert len(set(training_ops(48, seed=0))) == 48  # the recipe's: room for 48
    with pytest.raises(RLSettingsError, match=r"margin=0\.2"):  # it looped forever
        training_ops(4, seed=0, margin=0.2)
