"""Analyzers do exactly what is configured; the default is the paper's exact measurement."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from columna_gym import Measurement
from columna_gym.env import ColumnAEnv
from columna_gym.errors import InvalidInputError

SPEC = np.array([0.99, 0.01], np.float32)


def _episode(m: Measurement | None, *, seed=0, steps=12, **kw):
    env = ColumnAEnv(backend="pid", measurement=m, **kw)
    obs, info = env.reset(seed=seed)
    rows = [(obs, info)]
    for _ in range(steps):
        obs, _r, term, trunc, info = env.step(SPEC)
        rows.append((obs, info))
        if term or trunc:
            break
    return rows


def test_the_default_is_bit_for_bit_the_exact_env():
    a = _episode(None)
    b = _episode(Measurement())
    for (oa, _ia), (ob, ib) in zip(a, b, strict=True):
        assert np.array_equal(oa, ob) and "y_D_measured" not in ib
    assert a[-1][1]["iae_total"] == b[-1][1]["iae_total"]


def test_noise_has_the_configured_std_and_the_plant_is_untouched():
    m = Measurement(noise_std=(2e-3, 5e-4))
    kw = {"scenario": "hold", "horizon_min": 50_000.0}  # 10 000 steps: one sample each
    rows = _episode(m, steps=10_000, **kw)
    exact = _episode(None, steps=12, **kw)
    assert exact[-1][1]["iae_total"] == rows[12][1]["iae_total"]  # IAE on the true plant
    dy = np.array([i["y_D_measured"] - i["y_D"] for _, i in rows[1:]])
    dx = np.array([i["x_B_measured"] - i["x_B"] for _, i in rows[1:]])
    assert len(dy) == 10_000
    assert np.std(dy) == pytest.approx(2e-3, rel=0.05)
    assert np.std(dx) == pytest.approx(5e-4, rel=0.05)


def test_noisy_samples_stay_in_the_observation_space():
    """x_B = 0.01 under σ = 5e-3: some samples fall below the space's −1e-3. The observation
    is clipped to the space; ``info`` keeps the raw sample."""
    env = ColumnAEnv(
        backend="pid",
        scenario="hold",
        horizon_min=1500.0,
        measurement=Measurement(noise_std=(2e-3, 5e-3)),
    )
    env.reset(seed=0)
    raw = []
    for _ in range(300):
        obs, *_, info = env.step(SPEC)
        assert env.observation_space.contains(obs), obs
        raw.append(info["x_B_measured"])
        if info["x_B_measured"] >= -1e-3:
            assert obs[1] == np.float32(info["x_B_measured"])
    assert sum(x < -1e-3 for x in raw) >= 2  # the clip was exercised


def test_a_five_minute_dead_time_shows_the_previous_step_exactly():
    m = Measurement(dead_time_min=5.0)
    rows = _episode(m, op=(1.2, 0.55), submetric="target_acquisition")
    for (_, prev), (obs, info) in itertools.pairwise(rows):
        assert info["y_D_measured"] == prev["y_D"] and info["x_B_measured"] == prev["x_B"]
        assert obs[0] == np.float32(prev["y_D"])


def test_a_fork_carries_the_analyzer():
    env = ColumnAEnv(backend="pid", measurement=Measurement(dead_time_min=5.0))
    env.reset(seed=0)
    env.step(SPEC)
    fork = env.fork(hold_disturbance=False)
    o1, *_ = env.step(SPEC)
    o2, *_ = fork.step(SPEC)
    assert np.array_equal(o1, o2)


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"noise_std": (-1e-3, 0.0)}, "noise_std"),
        ({"noise_std": (np.nan, 0.0)}, "noise_std"),
        ({"dead_time_min": -1.0}, "dead_time_min"),
        ({"sample_min": 0.0}, "sample_min"),
        ({"regulatory": "measured"}, "regulatory"),
        ({"regulatory": "analyser"}, "regulatory"),
    ],
)
def test_bad_measurement_settings_are_named(kw, name):
    with pytest.raises(InvalidInputError, match=name):
        Measurement(**kw)


def test_a_dead_time_off_the_tick_grid_is_named():
    with pytest.raises(InvalidInputError, match="dead_time_min"):
        ColumnAEnv(measurement=Measurement(dead_time_min=0.07))


def test_loops_on_per_tick_instant_analyzers_are_the_loops_on_the_truth():
    """With a sample every tick and no dead time or noise, the loops see exactly the tick's
    starting composition, as the default loops do (the general tick, to rounding)."""
    from columna_gym.regulatory.batch_block import batch_tick_block
    from columna_gym.regulatory.closed_loop import TickSettings

    m = Measurement(sample_min=0.05, regulatory="analyzer")
    a = _episode(None, steps=2)
    one = ColumnAEnv(backend="pid")
    blk = batch_tick_block(one.col.model, TickSettings(), general=True)  # the analyzers' tick
    before = blk.fallbacks
    b = _episode(m, steps=2)
    assert blk.fallbacks == before  # every tick on RK4, as the default blocks ran
    for (_, ia), (_, ib) in zip(a, b, strict=True):
        assert ib.get("y_D") == pytest.approx(ia["y_D"], abs=1e-11)
        assert ib.get("LT") == pytest.approx(ia["LT"], abs=1e-9)


def test_loops_on_delayed_analyzers_control_differently():
    m = Measurement(sample_min=1.0, dead_time_min=1.0, regulatory="analyzer")
    a = _episode(Measurement(sample_min=1.0, dead_time_min=1.0), steps=6)
    b = _episode(m, steps=6)
    # the supervisor's view is built the same way; the loops' view is not
    assert abs(a[-1][1]["LT"] - b[-1][1]["LT"]) > 1e-4
    assert all(np.isfinite(i["iae"]) for _, i in b[1:])


def test_loops_on_analyzers_need_the_pid_backend_and_a_dividing_period():
    with pytest.raises(InvalidInputError, match="backend='pid'"):
        ColumnAEnv(backend="mpc", measurement=Measurement(regulatory="analyzer"))
    with pytest.raises(InvalidInputError, match="divides"):
        ColumnAEnv(backend="pid", measurement=Measurement(sample_min=1.5, regulatory="analyzer"))
