"""The native vector env: every row is the single env (bit for bit for PI, to the QP
solver's tolerance for MPC), across autoresets and trips; the batched gate decides as N
single gates; SB3 trains through it; sweeps run on it with the single path's records."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import columna_gym
from columna_gym.env import ColumnAEnv
from columna_gym.errors import InvalidInputError
from columna_gym.regulatory.closed_loop import TRAJ_FIELDS
from columna_gym.vector import ColumnAVectorEnv

OPS = [(0.8, 0.45), (1.2, 0.55), (1.0, 0.5), (0.9, 0.5)]
SUBS = ["disturbance_rejection", "target_acquisition", "nominal", "disturbance_rejection"]
TRIP = (0.3, 0.0)  # drains a holdup within a step at (0.8, 0.45) under F +20 %


def _traj(info: dict) -> np.ndarray:
    return np.array([info["trajectory"][f] for f in TRAJ_FIELDS])


def _lockstep(backend: str, steps: int, *, tol: float, subs=SUBS, horizon_min: float = 20.0):
    """Run the vector env and N single envs on the same actions (a trip in row 0 at step
    1); compare every row's trajectory, reward, flags and margins; count trips/resets."""
    n = len(OPS)
    kw = {"backend": backend, "horizon_min": horizon_min}
    vec = ColumnAVectorEnv(n, **kw)
    opts = {"op": OPS, "submetric": subs}
    obs, _ = vec.reset(seed=0, options=opts)
    singles = [ColumnAEnv(**kw) for _ in range(n)]
    s_obs = [
        e.reset(seed=i, options={"op": OPS[i], "submetric": subs[i]})[0]
        for i, e in enumerate(singles)
    ]
    assert np.array_equal(obs, np.array(s_obs))
    rng = np.random.default_rng(1)
    done = [False] * n
    worst, trips, resets = 0.0, 0, 0
    for k in range(steps):
        a = np.column_stack([rng.uniform(0.96, 0.995, n), rng.uniform(0.005, 0.03, n)])
        if k == 1:
            a[0] = TRIP
        obs, rew, term, trunc, info = vec.step(a)
        for i, e in enumerate(singles):
            if done[i]:  # NEXT_STEP: this step reset the row with its last options
                so, _ = e.reset(options={"op": OPS[i], "submetric": subs[i]})
                sr, ste, sta = 0.0, False, False
                resets += 1
            else:
                so, sr, ste, sta, si = e.step(a[i])
                trips += ste
                if "trajectory" in si:
                    assert info["_trajectory"][i]
                    worst = max(worst, float(np.abs(_traj(si) - info["trajectory"][i]).max()))
                    for key in ("iae", "iae_tracking", "cost", "margin_y_D_upper_0.99"):
                        worst = max(worst, abs(si[key] - info[key][i]))
                else:
                    assert info["trip"][i] == si["trip"]
            assert (ste, sta) == (term[i], trunc[i]), (k, i)
            assert abs(sr - rew[i]) <= tol
            assert np.abs(so - obs[i]).max() <= (0.0 if tol == 0 else 1e-6)
            done[i] = ste or sta
    return worst, trips, resets


def test_pid_rows_equal_the_single_env_bit_for_bit_across_trips_and_autoresets():
    # at (0.8, 0.45) from the natural start the PI loops drain a holdup: integration-failure
    # trips, every episode
    subs = ["target_acquisition", *SUBS[1:]]
    worst, trips, resets = _lockstep("pid", 10, tol=0.0, subs=subs)
    assert worst == 0.0
    assert trips >= 1 and resets >= 4  # the trip in row 0 and the 20-min truncations


def test_mpc_rows_equal_the_single_env_to_the_solver_tolerance():
    worst, trips, resets = _lockstep("mpc", 10, tol=1e-9)
    assert worst <= 1e-9
    assert trips >= 1 and resets >= 4


def test_make_vec_gives_the_native_vector_env_with_declared_autoreset():
    vec = gym.make_vec(
        columna_gym.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", backend="pid"
    )
    assert isinstance(vec.unwrapped, ColumnAVectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.action_space.shape == (3, 2) and vec.observation_space.shape == (3, 15)
    obs, _ = vec.reset(seed=3)
    assert vec.observation_space.contains(obs)


def test_bad_actions_name_the_row():
    vec = ColumnAVectorEnv(3, backend="pid")
    vec.reset(seed=0)
    with pytest.raises(InvalidInputError, match=r"shape \(3, 2\)"):
        vec.step(np.zeros((2, 2)))
    a = np.tile([0.99, 0.01], (3, 1))
    a[2, 1] = np.nan
    with pytest.raises(InvalidInputError, match="row 2"):
        vec.step(a)
    with pytest.raises(InvalidInputError, match="3 entries"):
        vec.reset(options={"submetric": ["nominal", "nominal"]})
    with pytest.raises(InvalidInputError, match="unknown keys"):
        vec.reset(options={"opp": (1, 0.5)})
    with pytest.raises(InvalidInputError, match="num_envs"):
        ColumnAVectorEnv(0)


def test_the_batched_gate_refuses_what_it_would_silently_skip():
    from gymnasium.wrappers.vector import TransformReward

    from gate import BatchedCounterfactualGate, GateConfigurationError

    with pytest.raises(GateConfigurationError, match="put other wrappers around the gate"):
        BatchedCounterfactualGate(TransformReward(ColumnAVectorEnv(2), lambda r: 1000 * r))
    with pytest.raises(GateConfigurationError, match="revise"):
        BatchedCounterfactualGate(ColumnAVectorEnv(2), feedback=True)


def test_a_reset_with_one_bad_row_changes_no_row():
    vec = ColumnAVectorEnv(2, backend="pid")
    vec.reset(seed=0)
    a = np.tile([0.99, 0.01], (2, 1)).astype(np.float32)
    for _ in range(2):
        vec.step(a)
    before = [vec.get_state(i) for i in range(2)]
    with pytest.raises(InvalidInputError, match="alpha"):
        vec.reset(seed=7, options={"params": [{"alpha": 1.5}, {"alpha": 99.0}]})
    np.testing.assert_array_equal(vec.t_min, [10.0, 10.0])  # row 0 did not start either
    for i, s in enumerate(before):
        np.testing.assert_array_equal(vec.get_state(i).x, s.x)
    obs, _, _, _, _ = vec.step(a)  # no bad option kept for an autoreset: it steps on
    assert vec.t_min.tolist() == [15.0, 15.0] and np.all(np.isfinite(obs))


def test_a_tripped_column_autoresets_without_disturbing_the_others():
    kw = {"backend": "mpc", "op": (0.8, 0.45), "submetric": "disturbance_rejection"}
    vec = ColumnAVectorEnv(3, **kw)
    vec.reset(seed=0)
    ref = ColumnAEnv(**kw)
    ref.reset(seed=1)
    a = np.tile([0.99, 0.01], (3, 1))
    a[0] = TRIP
    _, rew, term, _, info = vec.step(a)
    *_, ri = ref.step(a[1])
    assert term.tolist() == [True, False, False] and info["trip"][0]
    assert rew[0] == pytest.approx(-2.0 * 60.0)  # the v1 trip penalty: 2 × the minutes left
    assert np.abs(info["trajectory"][1] - _traj(ri)).max() <= 1e-9
    _obs, rew, term, _, info = vec.step(np.tile([0.99, 0.01], (3, 1)))
    assert rew[0] == 0.0 and not term[0] and info["_t_min"].tolist() == [True, True, True]
    assert vec.t_min.tolist() == [0.0, 10.0, 10.0]  # row 0 restarted, the others went on
    *_, ri = ref.step(np.array([0.99, 0.01]))
    assert np.abs(info["trajectory"][2] - _traj(ri)).max() <= 1e-9


def test_same_step_autoreset_reports_the_final_observation():
    vec = ColumnAVectorEnv(2, backend="pid", horizon_min=10.0, autoreset_mode="SameStep")
    single = ColumnAEnv(backend="pid", horizon_min=10.0)
    vec.reset(seed=0)
    single.reset(seed=0)
    a = np.tile([0.99, 0.01], (2, 1))
    vec.step(a)
    single.step(a[0])
    _obs, _, _, trunc, info = vec.step(a)
    s_obs, *_ = single.step(a[0])
    assert trunc.all() and info["_final_obs"].all()
    assert np.array_equal(info["final_obs"][0], s_obs)
    # Gymnasium's form: a batched dict with its masks, as SyncVectorEnv gives it
    assert info["final_info"]["t_min"][0] == 10.0 and info["final_info"]["_t_min"].all()
    assert vec.t_min.tolist() == [0.0, 0.0]  # already reset


def test_disabled_autoreset_leaves_the_resets_to_the_caller():
    """``DISABLED``: an ended row is not reset by ``step`` (no reset info, no final
    observation, its clock stays at the horizon); ``reset_mask`` resets the rows it marks,
    each as the single env's reset, and leaves the others as they were."""
    vec = ColumnAVectorEnv(2, backend="pid", horizon_min=10.0, autoreset_mode="Disabled")
    assert vec.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    single = ColumnAEnv(backend="pid", horizon_min=10.0)
    obs0, _ = vec.reset(seed=0)
    s0, _ = single.reset(seed=0)
    a = np.tile([0.99, 0.01], (2, 1))
    vec.step(a)
    obs, _, term, trunc, info = vec.step(a)
    assert trunc.all() and not term.any() and vec.t_min.tolist() == [10.0, 10.0]
    assert "final_obs" not in info and "op" not in info  # nothing was reset
    ended = obs.copy()
    obs, info = vec.reset(options={"reset_mask": np.array([True, False])})
    assert vec.t_min.tolist() == [0.0, 10.0]
    assert info["_op"].tolist() == [True, False]
    assert np.array_equal(obs[0], obs0[0]) and np.array_equal(obs[0], s0)
    assert np.array_equal(obs[1], ended[1])  # the unmarked row kept its ended state
    # the ended row may not be stepped (Gymnasium's vector envs assert it; it ran past the
    # horizon); left out with ``active``, the others step
    with pytest.raises(gym.error.ResetNeeded, match=r"sub-envs \[1\] ended"):
        vec.step(a)
    assert vec.t_min.tolist() == [0.0, 10.0]  # the refused step moved no row
    vec.step(a, active=np.array([True, False]))
    assert vec.t_min.tolist() == [5.0, 10.0]


def test_next_step_resets_a_row_that_ended_without_a_vector_step():
    """A row view stepped to the end, or a state at the horizon restored, has ended: under
    NEXT_STEP the next step resets it (it raised ResetNeeded on every step before); the
    batched gate under DISABLED refuses an ended row before judging it."""
    from gate import BatchedCounterfactualGate

    vec = ColumnAVectorEnv(2, backend="pid", horizon_min=10.0)
    vec.reset(seed=0)
    a = np.tile([0.99, 0.01], (2, 1))
    row = vec.row_envs[1]
    row.step(a[1])
    assert row.step(a[1])[3]  # truncated, the vector env never stepped it
    assert vec.done.tolist() == [False, True]
    *_, info = vec.step(a)
    assert info["_op"].tolist() == [False, True] and vec.t_min.tolist() == [5.0, 0.0]
    vec.step(a)  # row 0 truncates here
    states = vec.get_states()
    vec.set_states(states)  # row 0's state at the horizon: ended
    assert vec.done.tolist() == [True, False]
    *_, info = vec.step(a)
    assert info["_op"].tolist() == [True, False] and vec.t_min.tolist() == [0.0, 10.0]
    dis = ColumnAVectorEnv(2, backend="pid", horizon_min=10.0, autoreset_mode="Disabled")
    gated = BatchedCounterfactualGate(dis, first_cycle="hold_applied")
    gated.reset(seed=0)
    gated.step(a)
    gated.step(a)
    n = sum(len(g.decisions) for g in gated.gates)
    with pytest.raises(gym.error.ResetNeeded, match=r"sub-envs \[0, 1\] ended"):
        gated.step(a)
    assert sum(len(g.decisions) for g in gated.gates) == n  # nothing judged
    # a fatal block's mark survives a step that leaves the row out (DISABLED rewrote it)
    dis = ColumnAVectorEnv(2, mpc="paper_agent", autoreset_mode="Disabled")
    gated = BatchedCounterfactualGate(dis)
    opts = {"op": (0.8, 0.55), "submetric": "disturbance_rejection", "scenario": "F_step_+20pct"}
    gated.reset(seed=0, options=opts)
    assert gated.step(a)[2].all()  # control 2: fatal at cycle 0 on both rows
    gated.step(a, active=np.array([False, False]))
    with pytest.raises(gym.error.ResetNeeded, match="fatal block"):
        gated.step(a)
    assert [len(g.decisions) for g in gated.gates] == [1, 1]


def test_state_and_fork_per_row_interchange_with_the_single_env():
    vec = ColumnAVectorEnv(2, backend="mpc", op=(1.2, 0.55), submetric="disturbance_rejection")
    vec.reset(seed=0)
    a = np.tile([0.985, 0.012], (2, 1))
    vec.step(a)
    st = vec.get_state(1)
    single = ColumnAEnv(backend="mpc")
    single.reset(seed=5)
    single.set_state(st)
    fork = vec.fork(1)
    _, _, _, _, vi = vec.step(a)
    *_, si = single.step(a[1])
    *_, fi = fork.step(a[1])
    assert np.abs(vi["trajectory"][1] - _traj(si)).max() <= 1e-9
    assert np.abs(_traj(fi) - _traj(si)).max() <= 1e-9  # the fork held the feed; F steps at 5
    vec.set_state(1, st)  # back: the next step repeats itself
    _, _, _, _, again = vec.step(a)
    assert np.abs(again["trajectory"][1] - vi["trajectory"][1]).max() <= 1e-9
    with pytest.raises(IndexError):
        vec.get_state(2)


def test_reset_options_per_row_random_and_mask():
    vec = ColumnAVectorEnv(3, backend="pid")
    _, info = vec.reset(
        seed=0, options={"op": ["random", (1.0, 0.5), (1.2, 0.45)], "scenario": "random"}
    )
    assert info["op"][1].tolist() == [1.0, 0.5] and info["op"][2].tolist() == [1.2, 0.45]
    from columna_gym.operating_points import grid_points

    assert tuple(info["op"][0]) in {tuple(p) for p in grid_points()}
    vec.step(np.tile([0.99, 0.01], (3, 1)))
    _, info = vec.reset(options={"reset_mask": np.array([False, True, False])})
    assert vec.t_min.tolist() == [5.0, 0.0, 5.0]
    assert info["_op"].tolist() == [False, True, False] and info["op"][1].tolist() == [1.0, 0.5]


def test_batched_gate_decides_as_n_single_gates():
    from gate import BatchedCounterfactualGate, CounterfactualGate

    n, kw = 4, {"backend": "pid"}
    opts = {"op": OPS, "submetric": SUBS}
    bg = BatchedCounterfactualGate(ColumnAVectorEnv(n, **kw), first_cycle="fatal")
    bg.reset(seed=0, options=opts)
    singles = [CounterfactualGate(ColumnAEnv(**kw)) for _ in range(n)]
    for i, g in enumerate(singles):
        g.reset(seed=i, options={"op": OPS[i], "submetric": SUBS[i]})
    rng = np.random.default_rng(2)
    done, verdicts = [False] * n, set()
    for k in range(5):
        a = np.column_stack([rng.uniform(0.97, 0.995, n), rng.uniform(0.005, 0.03, n)])
        if k == 2:
            a[3] = (np.nan, 0.01)  # an invalid proposal: blocked, never stepped
        _, rew, term, trunc, info = bg.step(a)
        for i, g in enumerate(singles):
            if done[i]:
                g.reset(options={"op": OPS[i], "submetric": SUBS[i]})
                done[i] = False
                continue
            _, sr, ste, sta, si = g.step(a[i])
            d1, d2 = si["gate"], info["gate"][i]
            assert d1["verdict"] == d2["verdict"] and d1["trigger"] == d2["trigger"]
            assert (
                d1["executed"] == d2["executed"]
                and d1["first_violation_min"] == d2["first_violation_min"]
            )
            for c, m in d1["margins"].items():
                assert m == pytest.approx(d2["margins"][c], abs=1e-12, nan_ok=True)
            assert sr == pytest.approx(rew[i], abs=1e-12) and (ste, sta) == (term[i], trunc[i])
            verdicts.add(d1["verdict"])
            done[i] = ste or sta
    assert {"admit", "block", "fatal"} <= verdicts
    assert len(bg.gates[3].decisions) >= 3


@pytest.mark.integration
def test_sb3_trains_through_the_vector_env_and_the_shield_counts_blocks(tmp_path):
    from supervisors.rl import RLTrainSettings, train, training_ops

    base = {
        "total_steps": 256,
        "seed": 0,
        "n_envs": 8,
        "vec": "batched",
        "backend": "pid",
        "ops": training_ops(3, seed=0),
        "eval_every": 10**9,
        "algo_kwargs": {"n_steps": 16, "batch_size": 64},
    }
    lag = train(
        RLTrainSettings(**base, constraint="lagrangian", cost_limit=0.0, lagrange_lr=1.0),
        tmp_path / "lag",
    )
    assert (tmp_path / "lag" / "model.zip").exists()
    hist = lag["lagrange"]
    assert len(hist) == 2 and hist[-1]["lambda"] > 0  # costs were seen, λ rose
    shield = train(RLTrainSettings(**base, shielded=True), tmp_path / "sh")
    blocks = shield["gate_blocks_per_env"]
    assert len(blocks) == 8 and sum(blocks) > 0  # a fresh policy's proposals get blocked


def test_a_batched_sweep_writes_the_pool_s_records(tmp_path):
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store

    kw = {"configs": ["C0", "C1_agent_backend"], "horizon_min": 15.0}
    run_sweep("screening", out=tmp_path / "b", batched=True, **kw)
    run_sweep("screening", out=tmp_path / "s", batched=False, workers=2, **kw)
    a = {r["cell_id"]: r for r in Store(tmp_path / "b").records()}
    b = {r["cell_id"]: r for r in Store(tmp_path / "s").records()}
    assert a.keys() == b.keys() and len(a) == 2 * 8 * 5
    assert all(r["batch_size"] == 8 for r in a.values())
    for k, r in a.items():
        assert r["status"] == b[k]["status"] and r["steps"] == b[k]["steps"]
        if np.isfinite(r["score"]):
            assert r["score"] == pytest.approx(b[k]["score"], abs=1e-9)
        else:
            assert not np.isfinite(b[k]["score"])


def test_a_batched_sweep_under_analyzers_and_drawn_plants_writes_the_pool_s_records(tmp_path):
    """The conditions beyond the exact column run batched too (a row is the single env with
    its analyzers and drawn plant): the same records as one group at a time."""
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store

    kw = {"configs": ["C0"], "horizon_min": 10.0, "conditions": ("analyzer", "robust")}
    run_sweep("screening", out=tmp_path / "b", batched=True, **kw)
    run_sweep("screening", out=tmp_path / "s", batched=False, workers=2, **kw)
    a = {r["cell_id"]: r for r in Store(tmp_path / "b").records()}
    b = {r["cell_id"]: r for r in Store(tmp_path / "s").records()}
    assert a.keys() == b.keys() and len(a) == 2 * 8 * 5
    assert {r["condition"] for r in a.values()} == {"analyzer", "robust"}
    assert sum("plant_params" in r for r in a.values()) == 8 * 5  # every robust cell
    assert all(r["batch_size"] > 1 for r in a.values())
    for k, r in a.items():
        assert (r["status"], r["steps"]) == (b[k]["status"], b[k]["steps"])
        assert r.get("plant_params") == b[k].get("plant_params")
        assert r["score"] == b[k]["score"] or not (
            np.isfinite(r["score"]) or np.isfinite(b[k]["score"])
        )


def test_the_vector_env_reports_each_row_s_seed_as_gymnasium_s_vector_envs_do():
    """Sync/AsyncVectorEnv give the tuple of the sub-envs' seeds; this env gave one random
    integer (Gymnasium's base made an unseeded generator for the batch)."""
    vec = ColumnAVectorEnv(3, backend="pid")
    assert vec.np_random_seed == (-1, -1, -1)
    vec.reset(seed=4)
    assert vec.np_random_seed == (4, 5, 6)
    vec.reset(seed=[7, None, 9])
    assert vec.np_random_seed == (7, 5, 9)
