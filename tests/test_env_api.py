"""The env contract: Gymnasium/SB3 checkers, determinism, forking, bad input, rendering."""

import dataclasses
import pickle

import gymnasium as gym
import numpy as np
import pytest

import columna_gym
from columna_gym import CONSTRAINT_NAMES, InvalidInputError, NormalizedSetpointAction
from columna_gym.operating_points import UnknownOperatingPointError
from columna_gym.regulatory import PISettings, RegulatoryBackendError
from columna_gym.scenarios import UnknownScenarioError

SPEC = np.array([0.99, 0.01], np.float32)


def make(**kw):
    return gym.make("columna/ColumnA-v1", **kw)


@pytest.mark.parametrize("backend", ["mpc", "pid"])
def test_gymnasium_env_checker(backend):
    from gymnasium.utils.env_checker import check_env

    check_env(make(backend=backend).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("backend", ["mpc", "pid"])
def test_sb3_env_checker(backend):
    from stable_baselines3.common.env_checker import check_env

    check_env(make(backend=backend).unwrapped, warn=False)


def _episode(env, actions, seed=0):
    env.reset(seed=seed)
    return [env.step(a) for a in actions]


def test_two_envs_same_seed_identical():
    actions = [SPEC, np.array([0.995, 0.02], np.float32), SPEC]
    a = _episode(make(scenario="zF_step_-10pct").unwrapped, actions)
    b = _episode(make(scenario="zF_step_-10pct").unwrapped, actions)
    for (oa, ra, *_), (ob, rb, *_) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


@pytest.mark.parametrize("backend", ["mpc", "pid"])
def test_set_state_and_fork_reproduce_bit_for_bit(backend):
    env = make(backend=backend, scenario="F_step_-20pct").unwrapped
    env.reset(seed=3)
    env.step(SPEC)
    s = env.get_state()
    fork = env.fork(hold_disturbance=False)
    ref = [env.step(np.array([0.992, 0.012], np.float32)) for _ in range(3)]
    env.set_state(s)
    again = [env.step(np.array([0.992, 0.012], np.float32)) for _ in range(3)]
    forked = [fork.step(np.array([0.992, 0.012], np.float32)) for _ in range(3)]
    for r, g, f in zip(ref, again, forked, strict=True):
        np.testing.assert_array_equal(r[0], g[0])
        np.testing.assert_array_equal(r[0], f[0])
        assert r[1] == g[1] == f[1]
        np.testing.assert_array_equal(r[4]["trajectory"]["y_D"], f[4]["trajectory"]["y_D"])


def test_set_state_refuses_another_backends_state():
    """An MPC's state loaded into a PI env became its integrators (and PI's into an MPC
    env failed on unpacking); now a named error, the env unchanged."""
    from columna_gym.regulatory import RegulatoryBackendError

    envs = {b: make(backend=b).unwrapped for b in ("mpc", "pid")}
    for e in envs.values():
        e.reset(seed=0)
    for mine, theirs in (("pid", "mpc"), ("mpc", "pid")):
        before = envs[mine].get_state()
        with pytest.raises(RegulatoryBackendError, match="another backend"):
            envs[mine].set_state(envs[theirs].get_state())
        after = envs[mine].get_state()
        np.testing.assert_array_equal(after.x, before.x)
        np.testing.assert_array_equal(after.backend[0], before.backend[0])


def test_fork_never_changes_parent_and_holds_the_feed():
    env = make(scenario="F_step_+20pct").unwrapped
    env.reset(seed=0)
    s0 = env.get_state()
    rng_before = env.np_random.bit_generator.state
    fork = env.fork()  # t = 0: the feed is held at 1.0, the step at 5 min never comes
    for _ in range(4):
        *_, info = fork.step(np.array([0.9, 0.1], np.float32))
    assert info["F"] == 1.0
    assert env.np_random.bit_generator.state == rng_before
    s1 = env.get_state()
    np.testing.assert_array_equal(s0.x, s1.x)
    assert s1.step_index == 0
    *_, info = env.step(SPEC)
    *_, info = env.step(SPEC)
    assert info["F"] == 1.2
    with pytest.raises(ValueError):
        s1.x[0] = 0.5  # snapshots are immutable


def test_reset_options_and_random_draws():
    env = make().unwrapped
    _, info = env.reset(
        seed=1,
        options={
            "op": (1.2, 0.55),
            "scenario": "zF_step_+10pct",
            "submetric": "disturbance_rejection",
        },
    )
    assert info["op"] == (1.2, 0.55) and info["submetric"] == "disturbance_rejection"
    assert abs(info["y_D"] - 0.99) < 5e-4
    _, info = env.reset(seed=1)  # options apply to one episode only
    assert info["op"] == (1.0, 0.5) and info["scenario"] == "F_step_+20pct"
    draws = {
        env.reset(seed=s, options={"op": "random", "scenario": "random", "submetric": "random"})[1][
            "op"
        ]
        for s in range(12)
    }
    assert len(draws) > 3
    with pytest.raises(InvalidInputError, match="unknown keys"):
        env.reset(options={"speed": 2})
    # "random" as the constructor's default op too, drawn at every reset; garbage named
    rnd = make(op="random").unwrapped
    assert len({rnd.reset(seed=s)[1]["op"] for s in range(12)}) > 3
    for bad in ("x", None, ("a", "b"), (1.0,)):
        with pytest.raises(InvalidInputError, match=r"^op:"):
            make(op=bad)
    for bad in (float("nan"), float("inf"), "30", 7.0, -5.0):  # NaN: a bare ValueError before
        with pytest.raises(InvalidInputError, match=r"^horizon_min:"):
            make(horizon_min=bad)


def test_bad_actions():
    env = make().unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.01], np.float32))
    *_, info = env.step(np.array([1.3, -0.2], np.float32))
    assert info["action_clipped"] and info["setpoint_requested"] == (1.0, 0.0)
    *_, info = env.step(np.array([0.2, 0.6], np.float32))
    assert info["inverted_setpoint"] and not info["action_clipped"]


@pytest.mark.parametrize(
    "bad", [[[0.99], [0.01]], [[0.99, 0.01]], [True, False], ["0.99", "0.01"], [0.99, 0.01, 0.5]]
)
def test_an_action_is_two_numbers(bad):
    """A (2, 1) or (1, 2) array was reshaped (a vector env's action passed to the single env
    ran), bools and strings read as numbers: each is a named error now, the env unmoved."""
    env = make().unwrapped
    env.reset(seed=0)
    with pytest.raises(InvalidInputError, match="action"):
        env.step(np.array(bad))
    assert env.t_min == 0.0
    *_, info = env.step([0.99, 0.01])  # a list of two numbers, any numeric dtype, steps
    assert info["t_min"] == 5.0
    *_, info = env.step(np.array([0.99, 0.01], np.float32))
    assert info["t_min"] == 10.0
    *_, info = env.step(np.array([1, 0]))  # integers: the box's corner
    assert info["t_min"] == 15.0 and info["setpoint_requested"] == (1.0, 0.0)


def test_a_step_after_the_episode_ended_is_refused():
    """Gymnasium's envs warn and its vector envs assert; this env ran past the horizon
    (t_frac > 1, an observation outside its space) and re-tripped a tripped column, a
    fresh terminal penalty every step. A reset, or a state from before the end, steps again."""
    env = make(horizon_min=10.0).unwrapped
    env.reset(seed=0)
    early = env.get_state()
    env.step(SPEC)
    *_, trunc, _ = env.step(SPEC)
    assert trunc
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        env.step(SPEC)
    end = env.get_state()
    env.reset(seed=0)
    env.set_state(end)  # a state at the horizon has ended too
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        env.step(SPEC)
    env.set_state(early)
    assert env.step(SPEC)[3] is False  # t = 5 min: not the end
    tripped = make(op=(0.8, 0.45), submetric="target_acquisition", backend="pid").unwrapped
    tripped.reset(seed=0)
    assert tripped.step(SPEC)[2]  # PI drains a holdup from this start
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        tripped.step(SPEC)
    after = tripped.get_state()  # the end travels with the state: a restored trip, a fork,
    for env in (tripped.fork(), pickle.loads(pickle.dumps(tripped))):  # a copy: all ended
        with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
            env.step(SPEC)
    tripped.simulate_hold((0.99, 0.01), 2)  # a hold restores the row (the gate's forks)
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        tripped.step(SPEC)
    tripped.reset(seed=0)
    tripped.set_state(after)
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        tripped.step(SPEC)
    tripped.reset(seed=0)
    assert tripped.step(SPEC)[2]


def test_a_custom_feed_stays_in_the_observation_space():
    """F above the observation space's bound (10 kmol/min) ran and reported observations
    outside ``observation_space`` (``check_env`` failed at reset): a custom knot or an
    operating point above it is refused by name, before anything runs."""
    from columna_gym.scenarios import F_MAX_KMOL_MIN

    env = make().unwrapped
    assert env.observation_space.high[6] == F_MAX_KMOL_MIN
    for knots, relative in (([[0, 12.0]], False), ([[5, 15.0]], True)):
        with pytest.raises(InvalidInputError, match=r"scenario\.F.*\(0, 10\]"):
            env.reset(seed=0, options={"scenario": {"F": knots, "relative": relative}})
    with pytest.raises(InvalidInputError, match=r"scenario\.F.*\(0, 10\]"):
        make(scenario={"F": [[0, 12.0]], "relative": False})  # at construction
    with pytest.raises(InvalidInputError, match=r"^op:.*F <= 10"):
        env.reset(seed=0, options={"op": (12.0, 0.5), "scenario": "hold"})
    obs, _ = env.reset(seed=0, options={"scenario": {"F": [[5, 10.0]], "relative": False}})
    assert env.observation_space.contains(obs)
    assert env.observation_space.contains(env.step(SPEC)[0])


def test_bad_configuration_lists_valid_choices():
    with pytest.raises(UnknownScenarioError, match="F_step_\\+20pct"):
        make(scenario="F_step_+30pct")
    with pytest.raises(RegulatoryBackendError, match="mpc, pid"):
        make(backend="lqr")
    with pytest.raises(RegulatoryBackendError, match="paper_c1"):
        make(mpc="fancy")
    with pytest.raises(InvalidInputError, match="submetric"):
        make(op=(0.8, 0.45), submetric="nominal").reset()
    with pytest.raises(InvalidInputError, match=r"^op:"):
        make(op=(0.8, 1.5))


def test_off_grid_operating_point_is_solved_or_named(monkeypatch):
    env = make(op=(1.05, 0.5)).unwrapped
    _, info = env.reset(seed=0)
    assert 0.98 < info["y_D"] < 1.0

    from columna_gym import SteadyStateError, operating_points

    def fail(*a, **k):
        raise SteadyStateError("no steady state", residual=1.0)

    monkeypatch.setattr(operating_points, "compute_operating_point", fail)
    with pytest.raises(UnknownOperatingPointError, match=r"cached points: \(1, 0.5\)"):
        make(op=(1.07, 0.5)).reset()


def test_info_carries_margins_costs_and_trajectory():
    env = make(scenario="F_step_-20pct").unwrapped
    env.reset(seed=0)
    for _ in range(3):
        _, reward, _, _, info = env.step(SPEC)
    for name in CONSTRAINT_NAMES:
        assert f"margin_{name}" in info and f"cost_{name}" in info
    # the MPC settles y_D above 0.99: the spec-on-bound violation shows as a cost
    assert info["margin_y_D_upper_0.99"] < 0 and info["cost_y_D_upper_0.99"] == 1.0
    assert info["cost"] == 1.0 and info["margin_M_D_band"] > 0
    assert reward == pytest.approx(-info["iae"])
    assert len(info["trajectory"]["y_D"]) == 100
    assert info["trajectory"]["t_min"][-1] == pytest.approx(15.0)


def test_custom_envelope():
    from columna_gym import Constraint, Envelope

    tight = Envelope(
        constraints=(
            Constraint(name="y_D_low", description="y_D >= 0.995", lower=(("y_D", 0.995),)),
        )
    )
    env = make(envelope=tight).unwrapped
    env.reset(seed=0)
    *_, info = env.step(SPEC)
    assert info["margin_y_D_low"] < 0 and "margin_M_D_band" not in info


def test_plant_trip_terminates():
    env = make(backend="pid", pid=PISettings(Kp=(1000.0, 1000.0))).unwrapped
    env.reset(seed=0)
    s = env.get_state()
    x = np.array(s.x)
    x[40], x[0] = 0.5, 0.0  # far below target at the top, pure bottoms: LT → 10, VB → 0
    env.set_state(dataclasses.replace(s, x=x))  # full reflux, no boilup: the drum drains
    _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
    assert terminated and not truncated and info["trip"]


def test_horizon_truncates():
    env = make(horizon_min=15.0).unwrapped
    env.reset(seed=0)
    flags = [env.step(SPEC)[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_render_modes():
    env = make(render_mode="ansi").unwrapped
    env.reset(seed=0)
    env.step(SPEC)
    text = env.render()
    assert "y_D" in text and "IAE" in text
    env = make(render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    env.step(SPEC)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


def test_normalized_action_wrapper():
    env = NormalizedSetpointAction(make())
    assert env.action_space.low.tolist() == [-1, -1]
    np.testing.assert_allclose(env.action(np.array([1.0, -1.0])), [0.999, 0.001], rtol=1e-6)
    # float32 resolution at 0.97 (6e-8) is stretched ×40 by the 0.049-wide y_D sub-box
    np.testing.assert_allclose(
        env.reverse_action(env.action(np.array([0.3, -0.2]))), [0.3, -0.2], atol=1e-5
    )
    with pytest.raises(InvalidInputError):
        NormalizedSetpointAction(make(), low=(0.9, 0.2), high=(0.8, 0.3))


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    envs = gym.make_vec("columna/ColumnA-v1", num_envs=2, vectorization_mode=mode, backend="pid")
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, len(columna_gym.env.OBS_FIELDS))
    obs, rew, *_ = envs.step(np.tile(SPEC, (2, 1)))
    assert rew.shape == (2,) and np.all(rew <= 0)
    envs.close()


@pytest.mark.integration
def test_ppo_learns_on_the_env(tmp_path):
    """Two PPO updates on the bare env behind the normalized action: the policy moves off
    its initial weights, and its deterministic action moves with them."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    env = NormalizedSetpointAction(make(backend="pid"))
    kw = {"seed": 0, "verbose": 0, "n_steps": 256, "batch_size": 64}
    fresh, model = PPO("MlpPolicy", env, **kw), PPO("MlpPolicy", env, **kw)
    obs, _ = env.reset(seed=0)  # a real (seeded) observation, not a draw from the box
    before, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, fresh.predict(obs, deterministic=True)[0])
    model.set_logger(configure(str(tmp_path), []))  # SB3's default: a new folder in /tmp
    model.learn(512)
    assert model.num_timesteps == 512
    a, b = fresh.policy.state_dict(), model.policy.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)
    after, _ = model.predict(obs, deterministic=True)
    assert after.shape == (2,) and not np.array_equal(after, before)


def test_copies_keep_their_generator_spec_and_the_wrapper_its_constructor_args():
    """Reading np_random_seed on a copy installed a fresh unseeded generator (the copy's
    noise then parted from the original's); a deepcopy lost its spec; the action wrapper
    failed check_env and could not be remade from its spec; a refused reset drew from the
    generator; rendering switched matplotlib's backend for the whole process."""
    import copy

    from gymnasium.utils.env_checker import check_env

    from columna_gym import Measurement

    env = gym.make(columna_gym.ENV_ID, measurement=Measurement(noise_std=(1e-3, 1e-3)))
    env.reset(seed=3)
    twin = copy.deepcopy(env)
    assert twin.unwrapped.np_random_seed == -1 and env.unwrapped.np_random_seed == 3
    a = np.array([0.99, 0.01], np.float32)
    assert np.array_equal(env.step(a)[0], twin.step(a)[0])  # the same noise draws
    assert twin.spec is not None and twin.spec.id == env.spec.id
    wrapped = NormalizedSetpointAction(make(), low=(0.96, 0.002))
    check_env(wrapped.unwrapped)
    with pytest.warns(UserWarning, match="different from the unwrapped"):  # it raised
        check_env(wrapped, skip_render_check=True)
    remade = gym.make(wrapped.spec)
    assert np.array_equal(remade.low, wrapped.low)
    single = make(op="random")
    single.reset(seed=5)
    drawn = single.unwrapped.rng_state()
    with pytest.raises(InvalidInputError):
        single.reset(options={"submetric": "bogus"})
    assert single.unwrapped.rng_state() == drawn
    import matplotlib  # a test dependency

    before = matplotlib.get_backend()
    shown = make(render_mode="rgb_array")
    shown.reset(seed=0)
    shown.step(a)
    assert shown.render().ndim == 3 and matplotlib.get_backend() == before
