"""C0: the relay-tuned PI backend against the published nominal table (SPEC §3.6, §7.1)."""

import gymnasium as gym
import numpy as np
import pytest

import columna_gym  # noqa: F401  (registers the env)
from columna_gym.regulatory import (
    PISettings,
    RegulatoryBackendError,
    RegulatorySettingsError,
    TickSettings,
    simplified_decoupler,
)
from columna_gym.rollout import rollout
from columna_gym.scenarios import BASELINE_ARMS
from supervisors import FixedSpec

# SPEC §7.1, C0 (TL winner), 60 min, IAE against the applied (rate-limited) setpoints
C0_REF = {
    "F_step_+20pct": 0.331154,
    "F_step_-20pct": 0.303779,
    "zF_step_+10pct": 0.018017,
    "zF_step_-10pct": 0.017931,
    "yD_track_+0p5pct": 0.165345,
}
C0_AGG = 0.836227


def _c0_iaes(pid: PISettings | None = None) -> dict[str, float]:
    env = gym.make("columna/ColumnA-v1", backend="pid", pid=pid, protocol="baseline").unwrapped
    sup = FixedSpec()
    out = {}
    for arm in BASELINE_ARMS:
        res = rollout(env, sup.act, options={"scenario": arm}, on_reset=lambda i: sup.reset(info=i))
        out[arm] = res.iae_tracking
    return out


@pytest.fixture(scope="module")
def c0():
    return _c0_iaes()


@pytest.mark.parametrize("arm", BASELINE_ARMS)
def test_c0_each_arm_within_half_percent(c0, arm):
    assert c0[arm] == pytest.approx(C0_REF[arm], rel=5e-3)


def test_c0_aggregate(c0):
    assert sum(c0.values()) == pytest.approx(C0_AGG, rel=5e-3)


@pytest.mark.parametrize(("method", "violations"), [("cvodes", 117), ("rk4", 117)])
def test_c0_kpis_settling_and_violations(method, violations):
    """SPEC §7.1: under F −20 % C0 settles in 40.55 min with 117 off-spec samples.

    The count is of samples below 0.99 while the column sits 2.7e-8 below it, so it is
    sensitive to 1e-8 errors: both the compiled RK4 tick and CVODES per tick give 117.
    """
    env = gym.make(
        "columna/ColumnA-v1", backend="pid", protocol="baseline", tick=TickSettings(method=method)
    ).unwrapped
    res = rollout(
        env, lambda o, i: np.array([0.99, 0.01], np.float32), options={"scenario": "F_step_-20pct"}
    )
    k = res.kpis()
    assert k["settling_time_min"] == pytest.approx(40.55, abs=0.1)
    assert k["violations"] == violations


def test_a_failed_run_has_the_failed_kpis():
    """SPEC §6.1: C0 drains a holdup in its first tick at (0.8, 0.45) under target
    acquisition; its KPIs are the failed run's (they raised KeyError: no step finished)."""
    from columna_gym.metrics import FAILED_KPIS

    env = gym.make(
        "columna/ColumnA-v1",
        backend="pid",
        protocol="baseline",
        op=(0.8, 0.45),
        submetric="target_acquisition",
    ).unwrapped
    res = rollout(
        env, lambda o, i: np.array([0.99, 0.01], np.float32), options={"scenario": "F_step_+20pct"}
    )
    assert res.trip and res.steps == 1
    assert res.kpis() == FAILED_KPIS
    assert FAILED_KPIS["violations"] == -1 and FAILED_KPIS["light_yield"] == 0.0


def test_simc_shootout_candidates():
    # SPEC §3.6 aggregate IAEs: SIMC_1DoF 1.569578, SIMC_2DoF 1.565639,
    # SIMC_1DoF_with_decoupler 1.177608 (Kp 663.657 / 528.997, Ti 48)
    simc1 = PISettings(Kp=(18.4647, 14.7181), Ti=(48.0, 48.0), bias="nominal")
    assert sum(_c0_iaes(simc1).values()) == pytest.approx(1.569578, rel=5e-3)
    simc2 = PISettings(Kp=(18.4647, 14.7181), Ti=(48.0, 48.0), filter_tau_min=12.0)
    assert sum(_c0_iaes(simc2).values()) == pytest.approx(1.565639, rel=5e-3)
    G = np.array([[0.87540, -0.86176], [1.08460, -1.09824]])
    dec = simplified_decoupler(G)
    simc_dec = PISettings(
        Kp=(663.657, 528.997),
        Ti=(48.0, 48.0),
        decoupler=((dec[0, 0], dec[0, 1]), (dec[1, 0], dec[1, 1])),
    )
    assert sum(_c0_iaes(simc_dec).values()) == pytest.approx(1.177608, rel=5e-3)


@pytest.mark.parametrize(
    "bad",
    [
        {"Kp": (float("nan"), 37.9)},  # LT = 0: y_D fell to 0.19 in 10 min
        {"max_rate": float("nan")},  # the rate limiter silently off
        {"detune": float("nan")},
        {"mv_bounds": (10.0, 0.0)},
        {"Ti": (0.0, 11.85)},  # ZeroDivisionError
        {"Ti": (-1.0, 11.85)},
        {"filter_tau_min": -0.03},
        {"bias": "zero"},
        {"decoupler": ((float("nan"), 0.0), (0.0, 1.0))},
    ],
)
def test_bad_pi_settings_are_named(bad):
    """One error class for both backends' settings, a ValueError as before."""
    with pytest.raises(RegulatorySettingsError, match=next(iter(bad))) as exc:
        PISettings(**bad)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, RegulatoryBackendError)
    assert PISettings(Ti=(float("inf"), 11.85)).Ti[0] == float("inf")  # no integral action
