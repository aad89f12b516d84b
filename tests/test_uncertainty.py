"""Plant uncertainty: the plant integrates its true constants, the regulatory layer keeps its
nominal model, the defaults stay the paper's env, and bad constants are named."""

from __future__ import annotations

import numpy as np
import pytest

from columna_gym import ColumnA, ColumnAParameters, PlantParameters
from columna_gym.env import ColumnAEnv
from columna_gym.errors import InvalidInputError
from columna_gym.regulatory.closed_loop import (
    G_FIELDS,
    N_CONTROLLER,
    LoopParams,
    TickSettings,
    build_tick,
    loop_vector,
)
from columna_gym.uncertainty import PARAM_RANGES, RANDOM_SPREAD

SPEC = np.array([0.99, 0.01], np.float32)


def _run(env: ColumnAEnv, steps: int = 3, **reset):
    obs, info = env.reset(seed=0, **reset)
    out = [(obs, info)]
    for _ in range(steps):
        obs, _r, _term, _trunc, info = env.step(SPEC)
        out.append((obs, info))
    return out


def test_the_general_tick_at_nominal_constants_is_the_default_tick():
    """The parametric plant is the same equations: at Column A's constants it agrees with the
    constant-folded default tick to rounding (it is a separate function, so the default's
    compiled code, and every published number, is untouched)."""
    col = ColumnA()
    s = TickSettings()
    default = build_tick(col.model, s)
    general = build_tick(col.model, s, general=True)
    x = col.nominal_state()
    z = np.array([2.7, 3.2, 0.0, 0.0, 0.99, 0.01, 0.99, 0.01])
    assert z.size == N_CONTROLLER
    p = loop_vector(
        req=(0.985, 0.012), feed=(1.1, 0.52, 1.0), loops=LoopParams(Kp=(30, 30)), dt_min=0.05
    )
    g = np.array([1.5, 0.063, 0.5, 1.0, 0.0, 0.0, 0.0])
    assert g.size == len(G_FIELDS)
    a = [np.asarray(v).ravel() for v in default(x, z, p)[:3]]
    b = [np.asarray(v).ravel() for v in general(x, z, np.r_[p, g])[:3]]
    for va, vb in zip(a, b, strict=True):
        np.testing.assert_allclose(vb, va, rtol=0, atol=1e-12)


def test_a_nominal_plant_argument_is_bit_for_bit_the_default_env():
    a = _run(ColumnAEnv(backend="pid"))
    b = _run(ColumnAEnv(backend="pid", plant_params=PlantParameters()))
    c = _run(ColumnAEnv(backend="pid"), options={"params": {}})
    for (oa, _ia), (ob, _), (oc, ic) in zip(a, b, c, strict=True):
        assert np.array_equal(oa, ob) and np.array_equal(oa, oc)
        assert "plant_params" not in ic
    assert a[-1][1]["iae_total"] == c[-1][1]["iae_total"]


@pytest.mark.parametrize("backend", ["pid", "mpc"])
def test_the_plant_runs_its_constants_and_starts_at_its_own_steady_state(backend):
    plant = PlantParameters(alpha=1.45, tau_L=0.08, M0=0.55, qF=0.95)
    env = ColumnAEnv(backend=backend, plant_params=plant, scenario="hold")
    obs, info = env.reset(seed=0)
    assert info["plant_params"] == plant.as_dict() and env.plant == plant
    # the start is the true plant's on-spec steady state (the nominal sub-metric's meaning)
    true = ColumnA(params=ColumnAParameters(alpha=1.45, tau_L=0.08, M0=0.55))
    x0 = env.state_vector.copy()
    rhs = true.rhs(x0, LT=info["LT"], VB=info["VB"], qF=0.95)
    assert np.abs(rhs).max() < 1e-8
    assert obs[0] == pytest.approx(0.99, abs=1e-7) and obs[1] == pytest.approx(0.01, abs=1e-7)
    assert not np.allclose(x0, ColumnA().nominal_state(), atol=1e-3)
    for _ in range(2):
        _, _, term, _, info = env.step(SPEC)
        assert not term
    if backend == "pid":  # integral action holds the true steady state: that plant is integrated
        assert np.abs(env.state_vector - x0).max() < 2e-4
    else:  # the regulatory layer keeps its nominal model, so it moves the mismatched plant
        assert np.abs(env.state_vector - x0).max() > 1e-3
        nominal = ColumnAEnv(backend="mpc", scenario="hold")
        nominal.reset(seed=0)
        a_env, a_nom = env.backend.controller.lin.A, nominal.backend.controller.lin.A
        np.testing.assert_array_equal(a_env, a_nom)


def test_mismatch_changes_the_closed_loop():
    a = _run(ColumnAEnv(backend="pid", op=(1.2, 0.55)))
    b = _run(ColumnAEnv(backend="pid", op=(1.2, 0.55)), options={"params": {"alpha": 1.6}})
    assert b[0][1]["plant_params"]["alpha"] == 1.6
    assert abs(a[-1][1]["iae_total"] - b[-1][1]["iae_total"]) > 1e-4


def test_random_draws_are_seeded_and_within_the_documented_spread():
    env = ColumnAEnv(backend="pid", plant_params="random", scenario="hold")
    draws = [env.reset(seed=s)[1]["plant_params"] for s in (0, 1, 0)]
    assert draws[0] == draws[2] and draws[0] != draws[1]
    nom = PlantParameters().as_dict()
    for d in draws:
        for k, v in d.items():
            lim = RANDOM_SPREAD[k] if k == "qF" else RANDOM_SPREAD[k] * nom[k]
            assert abs(v - nom[k]) <= lim + 1e-12


def test_a_seed_meets_one_drawn_plant_whatever_its_scenario_draws():
    """The plant is drawn first from the row's generator: a stochastic feed, a "random"
    scenario or operating point draw after it (they drew before it, so one seed met another
    plant on those arms than on its step arms, and arms compared plant and scenario at once)."""
    env = ColumnAEnv(backend="pid", plant_params="random", op=(1.2, 0.55))
    asked = [
        {"scenario": "F_step_+20pct"},
        {"scenario": "feed_stochastic"},
        {"scenario": "random"},
        {"op": "random", "scenario": "F_ramp_+20pct"},
        {"submetric": "random"},
    ]
    plants = [env.reset(seed=0, options=o)[1]["plant_params"] for o in asked]
    assert all(p == plants[0] for p in plants) and plants[0] != PlantParameters().as_dict()
    assert env.reset(seed=1)[1]["plant_params"] != plants[0]


def test_a_fork_continues_on_the_same_plant():
    env = ColumnAEnv(backend="pid", plant_params={"alpha": 1.55, "tau_L": 0.05})
    env.reset(seed=0)
    env.step(SPEC)
    fork = env.fork(hold_disturbance=False)
    assert fork.plant == env.plant
    o1, *_ = env.step(SPEC)
    o2, *_ = fork.step(SPEC)
    assert np.array_equal(o1, o2)


@pytest.mark.parametrize(
    ("value", "name"),
    [
        ({"volatility": 1.5}, "unknown parameter"),
        ({"alpha": 0.9}, "params.alpha"),
        ({"tau_L": 0.0}, "params.tau_L"),
        ({"M0": -0.5}, "params.M0"),
        ({"qF": 1.2}, "params.qF"),
        ({"alpha": float("nan")}, "params.alpha"),
        ("randomly", "params"),
    ],
)
def test_bad_constants_are_named(value, name):
    with pytest.raises(InvalidInputError, match=name):
        PlantParameters.parse(value, np.random.default_rng(0))
    env = ColumnAEnv(backend="pid")
    with pytest.raises(InvalidInputError, match=name):
        env.reset(seed=0, options={"params": value})


def test_none_is_the_nominal_plant_per_row_too():
    from columna_gym.vector import ColumnAVectorEnv

    assert PlantParameters.parse(None) == PlantParameters()
    vec = ColumnAVectorEnv(2, backend="pid")
    _, info = vec.reset(seed=0, options={"params": [None, {"alpha": 1.6}]})
    assert vec.core.plants[0].nominal and vec.core.plants[1].alpha == 1.6
    assert info["_plant_params"].tolist() == [False, True]


def test_every_constant_has_a_range_and_a_spread():
    assert set(PARAM_RANGES) == set(RANDOM_SPREAD) == set(PlantParameters().as_dict())


def test_a_plant_drawn_per_episode_does_not_keep_a_model_each():
    """Each drawn plant solves its start on a column of its own; the process's shared models
    (compiled code is cached per model) must not gain one per reset (0.12 MB each, forever),
    nor the integrators of a start that had to let the plant settle keep theirs."""
    import gc

    from columna_gym import simulator
    from columna_gym.column import get_model
    from columna_gym.env import ColumnAEnv
    from columna_gym.model import ColumnAModel
    from columna_gym.operating_points import _plant_column, plant_start_state

    env = ColumnAEnv(
        op=(1.2, 0.55), submetric="disturbance_rejection", backend="pid", plant_params="random"
    )
    env.reset(seed=0)
    shared = get_model.cache_info().currsize
    for _ in range(12):
        env.reset()
    rng = np.random.default_rng(0)
    for _ in range(24):  # natural steady states at (0.8, 0.45): some settle by integration
        plant_start_state(PlantParameters.draw(rng), (0.8, 0.45), "target_acquisition")
    gc.collect()
    live = sum(type(o) is ColumnAModel for o in gc.get_objects())  # no attribute access
    assert get_model.cache_info().currsize == shared
    held = _plant_column.cache_info().currsize  # the drawn-plant columns' cache (at most 8)
    assert held <= 8  # 36 plants drawn: an unbounded cache would hold 24 here
    assert live <= shared + held and len(simulator._CACHE) <= live
