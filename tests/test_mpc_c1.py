"""C1: the ``paper_c1`` linear MPC against the published tables (SPEC §4, §7.1, §7.2, §7.5)."""

import numpy as np
import pytest

from columna_gym.operating_points import grid_points
from columna_gym.regulatory import (
    MPCSettings,
    RegulatoryBackendError,
    RegulatorySettingsError,
    mpc_preset,
)
from conftest import fixed_spec_iaes

# SPEC §7.1, nominal, 60 min, fresh MPC per scenario (the regularization sweep), arms in order
# F+20, F−20, zF+10, zF−10, yD +0.5 % (tracked)
C1_FRESH = {
    1: [0.013022, 0.014202, 0.005029, 0.005534, 0.071156],
    10: [0.026746, 0.028609, 0.005606, 0.006482, 0.090681],
    100: [0.115715, 0.120919, 0.007595, 0.010781, 0.139607],
    1000: [0.370967, 0.301677, 0.013045, 0.019090, 0.214508],
}
C1_REUSED_X1 = [0.013022, 0.020575, 0.011834, 0.005645, 0.071299]  # c1_baseline_kpis.json
C0 = [0.331154, 0.303779, 0.018017, 0.017931, 0.165345]


@pytest.mark.parametrize("mult", [1, 10, 100, 1000])
def test_nominal_fresh_each_arm_within_half_percent(mult):
    got = fixed_spec_iaes(backend="mpc", mpc=mpc_preset("paper_c1", multiplier=mult))
    np.testing.assert_allclose(got, C1_FRESH[mult], rtol=5e-3)


def test_nominal_reused_column_and_aggregates():
    got = fixed_spec_iaes(backend="mpc", mpc="paper_c1_reused")
    np.testing.assert_allclose(got, C1_REUSED_X1, rtol=5e-3)
    assert sum(got) == pytest.approx(0.122375, rel=5e-3)
    fresh = fixed_spec_iaes(backend="mpc", mpc="paper_c1")
    assert sum(fresh) == pytest.approx(0.108944, rel=5e-3)
    # C1 ×1 beats C0 on 5 of 5 arms (the linear-MPC-baseline gate); C0/C1 = 6.83
    assert all(c1 < c0 for c1, c0 in zip(got, C0, strict=True))
    assert sum(C0) / sum(got) == pytest.approx(6.833, rel=5e-3)


@pytest.mark.parametrize(
    ("mult", "ref"), [(1, 776.35), (10, 565.07), (100, 147.41), (1000, 106.04)]
)
def test_worst_corner_regularization_sweep(mult, ref):
    # SPEC §7.2: (0.8, 0.45), target acquisition, 240 min, fresh MPC per scenario
    got = fixed_spec_iaes(
        backend="mpc",
        mpc=mpc_preset("paper_c1", multiplier=mult),
        op=(0.8, 0.45),
        submetric="target_acquisition",
    )
    assert sum(got) == pytest.approx(ref, rel=5e-3)  # measured: <= 0.02 % (reproduction.md)


def test_worst_corner_reused_probe():
    # SPEC §7.4: ×1 reused, per-scenario 160.72, 152.23, 164.07, 141.35, 151.57; agg 769.94
    got = fixed_spec_iaes(
        backend="mpc", mpc="paper_c1_reused", op=(0.8, 0.45), submetric="target_acquisition"
    )
    # measured: <= 0.03 % (docs/reproduction.md)
    np.testing.assert_allclose(got, [160.72, 152.23, 164.07, 141.35, 151.57], rtol=5e-3)


def _headline(preset: str, mult: float, submetric: str) -> float:
    per_op = [
        np.percentile(
            fixed_spec_iaes(
                backend="mpc", mpc=mpc_preset(preset, multiplier=mult), op=op, submetric=submetric
            ),
            95,
        )
        for op in grid_points(include_nominal=False)
    ]
    return float(np.percentile(per_op, 95))


@pytest.mark.slow  # the 16 OPs × 5 arms over the MPC, 240 min each
def test_headline_target_acquisition_comparator():
    # SPEC §7.5: P95 over OPs of per-OP P95 over arms, c1_off_nominal_baseline.json (×1) = 162.08
    assert _headline("paper_c1_reused", 1, "target_acquisition") == pytest.approx(162.08, rel=5e-3)


@pytest.mark.slow
def test_headline_disturbance_rejection_comparator():
    # SPEC §7.5: ×100 = 0.3833 (the reference skipped (0.8, 0.475); we have its pre-stage)
    assert _headline("paper_c1_reused", 100, "disturbance_rejection") == pytest.approx(
        0.3833, rel=5e-3
    )


def test_collocation_map_is_radau_iia(col):
    """The paper preset's discretization is one step of 2-stage Radau IIA; the exact hold
    gives a legitimately different controller (+24 % / +33 % on the ×1 F arms)."""
    from columna_gym.regulatory.mpc import discretize

    x0 = col.nominal_state()
    lin = col.linearize(x0, LT=2.70629, VB=3.20629)
    Ad, _, _ = discretize(lin, 5.0, "collocation")
    Z = 5.0 * lin.A
    ev = np.linalg.eigvals(Z)
    R = (1 + ev / 3) / (1 - 2 * ev / 3 + ev**2 / 6)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(Ad)), np.sort_complex(R), rtol=1e-8, atol=1e-12
    )
    zoh = fixed_spec_iaes(backend="mpc", mpc=MPCSettings(discretization="zoh"))
    assert zoh[0] / C1_FRESH[1][0] == pytest.approx(1.24, abs=0.02)
    assert zoh[1] / C1_FRESH[1][1] == pytest.approx(1.33, abs=0.02)


def test_bad_mpc_settings():
    with pytest.raises(RegulatoryBackendError, match="paper_agent"):
        mpc_preset("paper")
    with pytest.raises(RegulatoryBackendError, match="memory"):
        MPCSettings(memory="forever")


def test_dense_solver_through_qpsolvers_gives_the_same_controller():
    import dataclasses

    daqp = dataclasses.replace(mpc_preset("paper_c1"), solver="daqp", solver_options=())
    np.testing.assert_allclose(fixed_spec_iaes(backend="mpc", mpc=daqp), C1_FRESH[1], rtol=5e-4)


@pytest.mark.parametrize("preset", ["modern", "offset_free_paper"])
def test_offset_free_variants_remove_the_spec_on_bound_offset(preset):
    """What an engineer would use today: with a disturbance estimate the steady offset that
    puts y_D 6.3e-4 above its setpoint under F −20 % (paper_agent) disappears; ``modern`` also
    samples every minute on the exact hold. (The filtered estimate, gain 0.2 a sample, has
    it within 1e-6 after 3 h at 5-min samples: 2.7e-6 after 2 h.)"""
    import dataclasses

    import gymnasium as gym

    s = (
        mpc_preset("modern")
        if preset == "modern"
        else dataclasses.replace(mpc_preset("paper_c1"), offset_free=True)
    )
    env = gym.make(
        "columna/ColumnA-v1", scenario="F_step_-20pct", mpc=s, horizon_min=180.0
    ).unwrapped
    env.reset(seed=0)
    for _ in range(36):
        *_, info = env.step(np.array([0.99, 0.01], np.float32))
    assert abs(info["y_D"] - 0.99) < 1e-6 and abs(info["x_B"] - 0.01) < 1e-6
    if preset == "modern":
        assert info["mpc_solves"] == 5  # five 1-min samples per 5-min step


def test_an_offset_free_mpc_tracks_a_setpoint_change():
    """``modern`` after a setpoint change from (0.99, 0.01): with the estimate taken whole
    (gain 1) the loop fed its own model error back and drained a holdup at (0.98, 0.03); at
    (0.985, 0.02) it cycled with the bottoms flow negative. The filtered estimate tracks."""
    import dataclasses

    from columna_gym.env import ColumnAEnv

    def run(gain, sp):
        s = dataclasses.replace(mpc_preset("modern"), estimate_gain=gain)
        env = ColumnAEnv(backend="mpc", mpc=s, scenario="hold", horizon_min=120.0)
        env.reset(seed=0)
        out = []
        for _ in range(24):
            *_, term, _, info = env.step(np.array(sp, np.float32))
            if term:
                return out, info["trip"]
            out.append((info["y_D"], info["x_B"], min(info["D"], info["B"])))
        return np.array(out), None

    for sp in [(0.98, 0.03), (0.985, 0.02)]:
        traj, trip = run(mpc_preset("modern").estimate_gain, sp)
        assert trip is None and np.all(traj[:, 2] > 0)
        np.testing.assert_allclose(traj[-1, :2], sp, atol=1e-6)
    _, trip = run(1.0, (0.98, 0.03))
    assert trip is not None and "drained" in trip
    traj, trip = run(1.0, (0.985, 0.02))
    assert trip is None and np.ptp(traj[-6:, 1]) > 0.01 and np.any(traj[:, 2] < 0)


def test_a_persistent_offset_free_mpc_starts_its_estimate_afresh_at_a_reset():
    """The move is carried across episodes (the reused-MPC pattern); the disturbance
    estimate is not: the state jumps at a reset, and the last episode's one-step prediction
    read that jump as a disturbance (|w| 0.047 at a plant at its nominal steady state)."""
    from columna_gym.env import ColumnAEnv
    from columna_gym.regulatory import MPCSettings

    s = MPCSettings(name="p", memory="persistent", offset_free=True, linearization="nominal")
    env = ColumnAEnv(backend="mpc", mpc=s, scenario="F_step_+20pct", horizon_min=30)
    env.reset(seed=0)
    for _ in range(6):
        env.step(np.array([0.99, 0.01], np.float32))
    moved = env.controller.u_prev.copy()
    env.reset(seed=1, options={"scenario": "hold"})
    c = env.controller
    np.testing.assert_array_equal(c.u_prev, moved)  # the move, carried
    assert not np.any(c.w) and c.get_memory()[2] is None  # the estimate, afresh


def test_a_reused_mpc_carries_its_move_within_an_operating_point_only():
    """The move is a deviation from its controller's linearization: carried into another
    OP's controller (another QP) it started that episode from a move it never made."""
    from columna_gym.env import ColumnAEnv

    env = ColumnAEnv(backend="mpc", mpc="paper_c1_reused", scenario="F_step_+20pct")
    env.reset(seed=0)
    env.step(np.array([0.99, 0.01], np.float32))
    moved = env.controller.u_prev.copy()
    assert np.any(moved)
    env.reset(seed=0)  # the same OP and start: the same QP, the move carried
    np.testing.assert_array_equal(env.controller.u_prev, moved)
    env.reset(options={"op": (0.8, 0.45), "submetric": "target_acquisition"})
    assert not np.any(env.controller.u_prev)


@pytest.mark.parametrize(
    "bad",
    [
        {"max_rate": 0.0},
        {"max_rate": -0.01},
        {"max_rate": float("nan")},
        {"mv_bounds": (5, 1)},
        {"horizon": 2.5},  # failed late in numpy
        {"r": (-0.1, 0.1)},  # accepted: a negative move penalty
        {"q": (float("nan"), 1e4)},
        {"multiplier": float("nan")},
        {"offset_free": True, "memory": "cycle"},  # the estimate never formed
        {"estimate_gain": 0.0},  # the estimate never moved
        {"estimate_gain": 1.5},
        {"estimate_gain": float("nan")},
        {"memory": "forever"},
        {"discretization": "euler"},
        {"linearization": "end"},
    ],
)
def test_bad_mpc_settings_are_named(bad):
    """max_rate 0 meant no limiter and a negative one drove the setpoints away; the others
    passed, or failed late in scipy or numpy."""
    match = "offset_free" if bad.get("memory") == "cycle" else next(iter(bad))
    with pytest.raises(RegulatorySettingsError, match=match) as exc:
        MPCSettings(name="x", **bad)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, RegulatoryBackendError)
