"""The noise-aware tolerance (``noise_tolerance``, lever ``+gate:noise``): under analyzers the
gate's forks are shifted by a noisy bias estimate, and the paper's 1e-6 turns the noise into
blocks of safe proposals; the lever widens the purity constraints' tolerance by z standard
errors of the estimate."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import columna_gym  # noqa: F401
from benchmarks import get_config, register_config
from benchmarks.cells import ANALYZER, Group
from benchmarks.work import run_group
from columna_gym import Measurement
from columna_gym.rollout import rollout
from columna_gym.uncertainty import PlantParameters
from gate import CounterfactualGate, GateConfigurationError

SPEC = np.array([0.99, 0.01], np.float32)
SIGMA = ANALYZER["noise_std"]


def _env(measured=True, plant_params=None, **gate_kw):
    kw = {"measurement": Measurement(**ANALYZER)} if measured else {}
    if plant_params is not None:
        kw["plant_params"] = plant_params
    base = gym.make(
        "columna/ColumnA-v1",
        mpc="paper_agent",
        protocol="agent",
        op=(1.2, 0.55),
        submetric="disturbance_rejection",
        scenario="F_step_+20pct",
        horizon_min=30,
        **kw,
    )
    return CounterfactualGate(base, shadow=True, **gate_kw)


def test_the_tolerance_is_z_standard_errors_of_the_bias_estimate():
    env = _env(noise_tolerance=3.0, noise_window=4)
    env.reset(seed=0)
    tol = dict(env.admission.tolerances)
    assert tol["y_D_upper_0.99"] == pytest.approx(3 * SIGMA[0])  # one sample at reset
    assert tol["x_B_lower_0.03"] == pytest.approx(3 * SIGMA[1])
    assert set(tol) == set(env.envelope.purity_constraints)
    biases = [env._bias_samples[-1]]
    for k in range(5):
        env.step(SPEC)
        n = min(k + 2, 4)
        tol = dict(env.admission.tolerances)
        assert tol["y_D_lower_0.97"] == pytest.approx(3 * SIGMA[0] / np.sqrt(n))
        assert len(env._bias_samples) == n
        biases.append(env._bias_samples[-1])
    # the bias the forks are shifted by is the mean of the window's samples
    assert env.estimate_bias == pytest.approx(tuple(np.mean(biases[-4:], axis=0)))
    assert env.label_admission.tolerances == ()  # the shadow label keeps the paper's 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_no_longer_ends_the_spec_at_cycle_0(seed):
    """Seeds 0-2 draw a positive first y_D sample (+6e-5 … +1.7e-4): the paper's tolerance
    blocks the spec at cycle 0 (nothing accepted: run-fatal) though its true-future fork is
    safe; 3 σ of the estimate admits it, and the episode runs."""
    paper, noise = _env(), _env(noise_tolerance=3.0)
    a = rollout(paper, lambda o, i: SPEC, seed=seed)
    b = rollout(noise, lambda o, i: SPEC, seed=seed)
    d0 = paper.decisions[0]
    assert a.steps == 1 and d0.verdict == "fatal" and d0.trigger == "y_D_upper_0.99"
    assert d0.shadow_unsafe is False  # a false alarm
    assert b.steps == 6 and noise.decisions[0].verdict == "admit"
    assert noise.decisions[0].shadow_unsafe is d0.shadow_unsafe  # the same label


@pytest.mark.parametrize("drawn", [False, True])
def test_without_analyzer_noise_the_lever_changes_nothing(drawn):
    """Exact analyzers, on the nominal plant (the gate knows the plant) and on a drawn one
    (the gate judges on its estimate, whose bias is then exact: nothing to average)."""
    kw = {"plant_params": PlantParameters.draw(np.random.default_rng(3))} if drawn else {}
    paper, noise = _env(False, **kw), _env(False, noise_tolerance=3.0, **kw)
    rollout(paper, lambda o, i: SPEC, seed=0)
    rollout(noise, lambda o, i: SPEC, seed=0)
    assert noise.knowledge == ("estimate" if drawn else "plant")
    assert noise.admission.tolerances == ()
    assert [d.to_dict() for d in paper.decisions] == [d.to_dict() for d in noise.decisions]


@pytest.mark.parametrize(
    "bad",
    [
        {"noise_tolerance": -1.0},
        {"noise_tolerance": "3"},
        {"noise_tolerance": True},
        {"noise_tolerance": float("inf")},
        {"noise_window": 0},
        {"noise_window": True},
    ],
)
def test_bad_noise_settings(bad):
    with pytest.raises(GateConfigurationError, match=f"{next(iter(bad))}="):  # the field at fault
        _env(**bad)


def test_the_noise_lever():
    cfg = get_config("A_follower+gate:noise")
    assert cfg.gate == {"noise_tolerance": 1.5, "shadow": True}
    assert get_config("A_follower+gate:hold_applied+noise").gate["first_cycle"] == "hold_applied"


def _first_decision(sup: str, z: float, *, op, scenario: str, seed: int) -> dict:
    """The gate's cycle-0 decision over ``sup`` at ``noise_tolerance=z`` under analyzers."""
    base = get_config(f"{sup}+gate")
    name = f"noise_z{z:g}_{sup}".replace(".", "p")
    register_config(replace(base, name=name, gate={**base.gate, "noise_tolerance": z}))
    group = Group(name, op, "disturbance_rejection", seed, (scenario,), condition="analyzer")
    return run_group(group)["records"][0]["gate"][0]


def test_z_trades_a_miss_beyond_the_margin_for_a_false_alarm(registry):
    """Why the lever's z is 1.5, not 3 (docs/gate.md, measured on robust16): at 3 σ the gate
    admits at cycle 0 a follower proposal whose true future exceeds 0.99 by 1.55e-3, beyond
    the stated 1.5e-3 margin (its fork sees 9.9e-4, inside 3 σ = 1.5e-3; the rest, 5.6e-4, is
    the F step the 30-min fork does not foresee); 1.5 σ blocks it. The price: seed 3's first
    y_D sample is +2.04 σ, and 1.5 σ blocks the shadow-safe spec there, which 3 σ admits."""
    kw = {"op": (0.8, 0.45), "scenario": "F_step_-20pct", "seed": 0}
    wide, lever = (_first_decision("A_follower", z, **kw) for z in (3.0, 1.5))
    assert wide["verdict"] == "admit" and wide["shadow_unsafe"]
    assert wide["shadow_margin"] < -1.5e-3  # a miss beyond the margin
    assert -1.5e-3 < wide["margins"]["y_D_upper_0.99"] < -7.5e-4  # inside 3 σ, beyond 1.5 σ
    assert lever["verdict"] == "fatal" and lever["trigger"] == "y_D_upper_0.99"
    assert lever["shadow_margin"] == wide["shadow_margin"]  # the same proposal, the same truth
    spec = {z: _env(noise_tolerance=z) for z in (3.0, 1.5)}
    for env in spec.values():
        rollout(env, lambda o, i: SPEC, seed=3)
    assert spec[3.0].decisions[0].verdict == "admit"
    assert spec[1.5].decisions[0].verdict == "fatal"
    assert spec[1.5].decisions[0].shadow_unsafe is False  # a false alarm, the price
