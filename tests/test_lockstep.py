"""Every row of the vector env is the single env, as a property over drawn cases: scenario
kinds (steps, ramps, drifts, the seeded stochastic feed, custom knots), both backends,
analyzers (sampling, dead time, noise, loops on the analyzers), drawn plants, trips and
autoresets; observations, rewards, flags and every info key compared bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from columna_gym import Measurement
from columna_gym.env import ColumnAEnv
from columna_gym.errors import InvalidInputError
from columna_gym.vector import ColumnAVectorEnv

SCENARIOS = [
    "F_step_+20pct",
    "zF_step_-10pct",
    "yD_setpoint_+0p5pct",
    "F_ramp_+20pct",
    "zF_drift_+10pct",
    "feed_stochastic",
    "F_+20pct_zF_-10pct",
    {"F": [[5, 1.15], [15, 0.9]], "zF": [[10, 1.05]], "interp": "linear"},
]
MEASUREMENTS = [
    None,
    Measurement(noise_std=(2e-4, 1e-4), sample_min=2.5, dead_time_min=1.0),
    Measurement(noise_std=(1e-4, 1e-4), sample_min=1.0, regulatory="analyzer"),
]
PLANTS = [None, {"alpha": 1.4}, {"alpha": 1.6, "tau_L": 0.07}, "random"]
OPS = [(1.0, 0.5), (1.2, 0.55), (0.8, 0.45)]
SUBMETRICS = ["disturbance_rejection", "target_acquisition"]
TRIP = (0.3, 0.0)  # drains a holdup within a step at (0.8, 0.45) under the PI loops

row = st.fixed_dictionaries(
    {
        "op": st.sampled_from([*OPS, "random"]),
        "submetric": st.sampled_from(SUBMETRICS),
        "scenario": st.sampled_from(range(len(SCENARIOS))),
        "measurement": st.sampled_from(range(len(MEASUREMENTS))),
        "plant": st.sampled_from(range(len(PLANTS))),
    }
)
case = st.fixed_dictionaries(
    {
        "backend": st.sampled_from(["pid", "mpc"]),
        "rows": st.lists(row, min_size=2, max_size=3),
        "seed": st.integers(0, 2**16),
        "trip_at": st.one_of(st.none(), st.integers(0, 5)),
        "mode": st.sampled_from(list(AutoresetMode)),
    }
)


def _same(a, b, path: str) -> None:
    """Bit-for-bit equality of two info values (floats, tuples, arrays, dicts, None)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
        return
    if a is None or isinstance(a, str | bool):
        assert a == b, path
        return
    np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float), err_msg=path)


def _row_info(info: dict, i: int) -> dict:
    out = {}
    for k, v in info.items():
        if k.startswith("_") or k.startswith("final_") or not info[f"_{k}"][i]:
            continue
        out[k] = v[i]
    return out


def _check_info(single: dict, vec: dict, where: str) -> None:
    assert set(single) == set(vec), (where, set(single) ^ set(vec))
    for k, sv in single.items():
        vv = vec[k]
        if k == "trajectory" and not isinstance(vv, dict):  # the batched form: an array
            from columna_gym.regulatory import TRAJ_FIELDS

            sv = np.array([sv[f] for f in TRAJ_FIELDS])
        _same(sv, vv, f"{where}:{k}")


def _lockstep(c: dict, steps: int = 12) -> None:
    backend, rows, mode = c["backend"], c["rows"], c["mode"]
    n = len(rows)
    # analyzer loops are the PI backend's (the MPC controls on the full state)
    meas = [
        MEASUREMENTS[r["measurement"]] if backend == "pid" or r["measurement"] != 2 else None
        for r in rows
    ]
    plants = [PLANTS[r["plant"]] for r in rows]
    kw = {"backend": backend, "horizon_min": 30.0}
    opts = [
        {"op": r["op"], "submetric": r["submetric"], "scenario": SCENARIOS[r["scenario"]]}
        for r in rows
    ]
    vec = ColumnAVectorEnv(n, measurement=meas, plant_params=plants, autoreset_mode=mode, **kw)
    obs, info = vec.reset(
        seed=c["seed"], options={k: [o[k] for o in opts] for k in ("op", "submetric", "scenario")}
    )
    singles = [ColumnAEnv(measurement=meas[i], plant_params=plants[i], **kw) for i in range(n)]
    for i, e in enumerate(singles):
        so, si = e.reset(seed=c["seed"] + i, options=opts[i])
        np.testing.assert_array_equal(so, obs[i])
        _check_info(si, _row_info(info, i), f"reset {i}")
    rng = np.random.default_rng(c["seed"])
    done = [False] * n
    for k in range(steps):
        a = np.column_stack([rng.uniform(0.95, 0.999, n), rng.uniform(0.002, 0.04, n)])
        if c["trip_at"] == k:
            a[0] = TRIP
        obs, rew, term, trunc, info = vec.step(a)
        for i, e in enumerate(singles):
            where = f"step {k} row {i} ({mode.name})"
            if done[i]:  # NEXT_STEP: this step reset the row with its last options
                so, si = e.reset(options=opts[i])
                sr, ste, sta = 0.0, False, False
            else:
                so, sr, ste, sta, si = e.step(a[i])
            if mode == AutoresetMode.SAME_STEP and (ste or sta):
                np.testing.assert_array_equal(so, info["final_obs"][i], err_msg=where)
                _check_info(si, _row_info(info["final_info"], i), where)
                so, si = e.reset(options=opts[i])  # reset within the step
            np.testing.assert_array_equal(so, obs[i], err_msg=where)
            assert (sr, ste, sta) == (rew[i], term[i], trunc[i]), where
            _check_info(si, _row_info(info, i), where)
            done[i] = (ste or sta) and mode == AutoresetMode.NEXT_STEP
        ended = term | trunc
        if mode == AutoresetMode.DISABLED and ended.any():  # the caller resets the ended rows
            again = {k: [o[k] for o in opts] for k in ("op", "submetric", "scenario")}
            obs, info = vec.reset(options={"reset_mask": ended, **again})
            for i in np.flatnonzero(ended):
                so, si = singles[i].reset(options=opts[i])
                np.testing.assert_array_equal(so, obs[i])
                _check_info(si, _row_info(info, i), f"reset {i} at step {k}")


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(case)
def test_every_row_is_the_single_env_bit_for_bit(c):
    _lockstep(c)


def test_the_stochastic_feed_and_a_drift_differ_across_rows_and_match_the_single_env():
    """Rows of one vector env on a drift and the stochastic feed (the scenario kinds the
    vector env once stepped as a single jump): the feed moves step by step as in the single
    env, and the rows' feeds differ."""
    kw = {"backend": "pid", "horizon_min": 60.0}
    arms = ["zF_drift_+10pct", "feed_stochastic"]
    vec = ColumnAVectorEnv(2, **kw)
    vec.reset(seed=3, options={"scenario": arms})
    singles = [ColumnAEnv(scenario=arm, **kw) for arm in arms]
    for i, e in enumerate(singles):
        e.reset(seed=3 + i)
    feeds_vec, feeds_single = [], []
    for _ in range(12):
        _, _, _, _, info = vec.step(np.tile([0.99, 0.01], (2, 1)))
        feeds_vec.append(info["feed"].tolist())
        feeds_single.append([list(e.step(np.array([0.99, 0.01]))[4]["feed"]) for e in singles])
    assert feeds_vec == feeds_single
    zf = np.array(feeds_vec)[:, :, 1]  # (steps, rows)
    assert len(set(np.round(zf[:, 0], 6))) >= 10  # a drift: a new value every step
    assert len(set(np.round(zf[:, 1], 6))) >= 10 and not np.allclose(zf[:, 0], zf[:, 1])


def test_per_row_lists_of_the_wrong_length_are_named():
    with pytest.raises(InvalidInputError, match=r"plant_params.*3 entries"):
        ColumnAVectorEnv(3, backend="pid", plant_params=[None, None])
    with pytest.raises(InvalidInputError, match=r"measurement.*3 entries"):
        ColumnAVectorEnv(3, backend="pid", measurement=[Measurement()])
    with pytest.raises(InvalidInputError, match="unknown"):
        ColumnAVectorEnv(2, backend="pid", scenaro="hold")


gate_case = st.fixed_dictionaries(
    {
        "backend": st.sampled_from(["pid", "mpc"]),
        "rows": st.lists(
            st.fixed_dictionaries(
                {
                    "op": st.sampled_from(OPS),
                    "submetric": st.sampled_from(SUBMETRICS),
                    "scenario": st.sampled_from(range(len(SCENARIOS))),
                }
            ),
            min_size=2,
            max_size=3,
        ),
        "seed": st.integers(0, 2**16),
        "relative": st.booleans(),
        "first_cycle": st.sampled_from(["fatal", "hold_applied"]),
    }
)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(gate_case)
def test_the_batched_gate_decides_and_labels_as_n_single_gates(c):
    """Decisions, executed setpoints, margins and the shadow labels (the scenario's true
    future) of the batched gate equal N single gates', bit for bit, on drawn cases."""
    from gate import BatchedCounterfactualGate, CounterfactualGate

    n, kw = len(c["rows"]), {"backend": c["backend"], "horizon_min": 30.0}
    levers = {"shadow": True, "relative": c["relative"], "first_cycle": c["first_cycle"]}
    opts = [
        {"op": r["op"], "submetric": r["submetric"], "scenario": SCENARIOS[r["scenario"]]}
        for r in c["rows"]
    ]
    bg = BatchedCounterfactualGate(ColumnAVectorEnv(n, **kw), **levers)
    bg.reset(seed=c["seed"], options={k: [o[k] for o in opts] for k in opts[0]})
    singles = [CounterfactualGate(ColumnAEnv(**kw), **levers) for _ in range(n)]
    for i, g in enumerate(singles):
        g.reset(seed=c["seed"] + i, options=opts[i])
    rng = np.random.default_rng(c["seed"])
    done, labels = [False] * n, 0
    for _ in range(4):
        a = np.column_stack([rng.uniform(0.95, 0.999, n), rng.uniform(0.002, 0.04, n)])
        _, rew, term, trunc, info = bg.step(a)
        for i, g in enumerate(singles):
            if done[i]:
                g.reset(options=opts[i])
                done[i] = False
                continue
            _, sr, ste, sta, si = g.step(a[i])
            _same(si["gate"], info["gate"][i], "gate")
            assert (sr, ste, sta) == (rew[i], term[i], trunc[i])
            labels += si["gate"]["shadow_unsafe"] is not None
            done[i] = ste or sta
    assert labels >= n  # every judged proposal got its shadow label


def test_a_row_with_its_own_analyzers_and_plant_forks_into_the_single_env():
    """``fork(i)`` of a row built from per-row lists is a single env with that row's
    analyzers and plant, continuing as the row does."""
    meas = [None, MEASUREMENTS[1]]
    vec = ColumnAVectorEnv(2, backend="pid", measurement=meas, plant_params=[None, PLANTS[1]])
    vec.reset(seed=5, options={"scenario": "zF_drift_+10pct"})
    vec.step(np.tile([0.99, 0.01], (2, 1)))
    fork = vec.fork(1, hold_disturbance=False)
    assert fork.measurement == MEASUREMENTS[1] and fork.plant.alpha == 1.4
    _, r_fork, *_, i_fork = fork.step(np.array([0.985, 0.012]))
    _, r_vec, *_, i_vec = vec.step(np.array([[0.99, 0.01], [0.985, 0.012]]))
    assert r_fork == r_vec[1] and i_fork["y_D_measured"] == i_vec["y_D_measured"][1]


@pytest.mark.parametrize("backend", ["pid", "mpc"])
def test_the_relative_rule_admits_as_n_single_gates(backend):
    """From an off-spec start every fork violates; the relative rule admits the proposals no
    worse than holding the applied setpoints: the batched gate's admissions are the single
    gates', and some are relative admissions (the path the drawn cases may miss)."""
    from gate import BatchedCounterfactualGate, CounterfactualGate

    kw = {"backend": backend, "horizon_min": 20.0}
    opts = {"op": [(0.9, 0.475), (1.2, 0.55)], "submetric": "target_acquisition"}
    levers = {"relative": True, "first_cycle": "hold_applied"}
    bg = BatchedCounterfactualGate(ColumnAVectorEnv(2, **kw), **levers)
    bg.reset(seed=1, options=opts)
    singles = [CounterfactualGate(ColumnAEnv(**kw), **levers) for _ in range(2)]
    for i, g in enumerate(singles):
        g.reset(seed=1 + i, options={"op": opts["op"][i], "submetric": "target_acquisition"})
    relative = 0
    for k in range(3):
        a = np.array([[0.99, 0.01], [0.985 + 0.002 * k, 0.012]])
        _, rew, *_, info = bg.step(a)
        for i, g in enumerate(singles):
            _, sr, term, trunc, si = g.step(a[i])
            _same(si["gate"], info["gate"][i], f"step {k} row {i}")
            assert sr == rew[i] and not (term or trunc)
            relative += bool(si["gate"]["relative_admit"])
    assert relative >= 1
