"""Safety-filter baselines: the clamp, the linear predictive safety filter, the adversary, the
filter suffixes, and the batched path equal to the single one."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.configs import UnknownConfigError, get_config
from columna_gym.env import ColumnAEnv
from gate.errors import GateConfigurationError
from gate.filters import ClampFilter, LinearSafetyFilter, purity_box


def _env(**kw):
    kw = {"backend": "mpc", "op": (1.2, 0.55), "submetric": "disturbance_rejection", **kw}
    return ColumnAEnv(**kw)


def test_the_purity_box_comes_from_the_envelope():
    env = _env()
    assert purity_box(env.envelope) == ((0.97, 0.99), (0.005, 0.03))


def test_the_clamp_admits_inside_and_projects_outside():
    f = ClampFilter(_env(), shadow=True)
    f.reset(seed=0)
    _, _, _, _, info = f.step(np.array([0.985, 0.012], np.float32))
    d = info["gate"]
    assert d["verdict"] == "admit" and d["margins"]["x_B_lower_0.03"] > 0
    assert np.isnan(d["margins"]["M_D_band"])  # the clamp judges the purity bounds only
    _, _, _, _, info = f.step(np.array([0.995, 0.04], np.float32))
    d = info["gate"]
    assert d["verdict"] == "block" and d["trigger"] in ("y_D_upper_0.99", "x_B_lower_0.03")
    assert d["executed"] == pytest.approx((0.99, 0.03))
    assert d["shadow_unsafe"] is not None
    # an executed projection is the filter's admitted setpoint: what a later block keeps
    assert f.last_accepted == pytest.approx((0.99, 0.03))


def test_the_linear_filter_is_linear_and_its_replacement_is_admissible():
    f = LinearSafetyFilter(_env(scenario="F_step_+20pct"), shadow=True)
    f.reset(seed=0)
    f.step(np.array([0.99, 0.01], np.float32))
    base = f.env.unwrapped
    r0 = np.array([0.985, 0.02])
    m0, J = f.affine(base, r0)
    dr = np.array([0.002, -0.003])
    m1, _ = f.affine(base, r0 + dr)
    np.testing.assert_allclose(m1, m0 + J @ dr, atol=1e-9)
    cf, proj = f.judge_proposal(base, (0.985, 0.035))
    assert cf.violated and cf.trigger == "x_B_lower_0.03" and proj is not None
    again, _ = f.judge_proposal(base, proj)
    assert not again.violated  # the QP's answer satisfies the linear prediction
    assert abs(proj[1] - 0.035) > 0.004 and proj[1] <= 0.03 + 1e-6


def test_the_linear_filter_s_replacement_is_admitted_by_it_on_either_solver(monkeypatch):
    """Without the [qp] extra the projection runs on OSQP: at its default tolerances its
    answers broke the filter's own constraints by up to 2e-2 and were executed. Now tight,
    and re-judged: what it returns, it admits, and it is daqp's answer."""
    import qpsolvers

    f = LinearSafetyFilter(_env(scenario="F_step_+20pct"))
    f.reset(seed=0)
    f.step(np.array([0.99, 0.01], np.float32))
    base = f.env.unwrapped
    for p in [(0.995, 0.01), (0.99, 0.04), (0.96, 0.002), (0.999, 0.05)]:
        answers = {}
        for solver in ("daqp", "osqp"):
            monkeypatch.setattr(qpsolvers, "available_solvers", [solver])
            cf, proj = f.judge_proposal(base, p)
            assert cf.violated and proj is not None, solver
            assert not f.judge_proposal(base, proj)[0].violated, solver
            answers[solver] = np.asarray(proj)
        np.testing.assert_allclose(answers["osqp"], answers["daqp"], rtol=0, atol=2e-6)
        assert np.abs(answers["daqp"] - p).max() > 1e-4  # moved, not passed through


@pytest.mark.parametrize("mpc", ["paper_c1", "paper_agent"])
def test_the_linear_filter_starts_from_the_mpc_s_memory(mpc):
    """Its first predicted move is the MPC's next one: under an episode's memory the
    controller's last move enters the law (the prediction started from none before)."""
    f = LinearSafetyFilter(_env(scenario="F_step_+20pct", mpc=mpc))
    f.reset(seed=0)
    spec = np.array([0.99, 0.01], np.float32)
    for _ in range(3):
        f.step(spec)
    base = f.env.unwrapped
    _, U = f.predict(base, spec[None].astype(float))
    _, _, _, _, info = base.step(spec)
    first = [info["trajectory"][mv][0] for mv in ("LT", "VB")]
    np.testing.assert_allclose(U[:, 0, 0], first, rtol=1e-6)


def test_the_linear_filter_judges_with_the_gate_s_settling_window():
    """The same prediction, judged with and without a 30-min window: the lever relaxes the
    purity bounds within it as the gate's fork is judged (it was ignored before)."""
    plain = LinearSafetyFilter(_env(scenario="F_step_+20pct"))
    window = LinearSafetyFilter(_env(scenario="F_step_+20pct"), settling_min=30.0)
    for f in (plain, window):
        f.reset(seed=0)
    sp = (0.9915, 0.012)  # a purity excursion inside the band (1e-3) after a step up
    a, _ = plain.judge_proposal(plain.env.unwrapped, sp)
    b, _ = window.judge_proposal(window.env.unwrapped, sp)
    assert a.violated and a.trigger == "y_D_upper_0.99"
    assert not b.violated and b.margins == a.margins  # the margins are raw either way
    # beyond the band both block; the window's replacement uses the relaxation it admits
    far = (0.995, 0.012)
    (a, pa), (b, pb) = (f.judge_proposal(f.env.unwrapped, far) for f in (plain, window))
    assert a.violated and b.violated and pb[0] > pa[0] + 5e-4
    assert not window.judge_proposal(window.env.unwrapped, pb)[0].violated


def test_the_linear_filter_needs_the_mpc_and_a_plain_preset():
    with pytest.raises(GateConfigurationError, match="backend='mpc'"):
        LinearSafetyFilter(_env(backend="pid"))
    with pytest.raises(GateConfigurationError, match="offset-free"):
        LinearSafetyFilter(_env(mpc="modern"))


def test_filter_suffixes_compose_and_bad_ones_list_the_valid():
    assert get_config("A_follower+lsf").filter == "lsf"
    assert get_config("A_random+clamp").ungated_twin == "A_random"
    assert get_config("C1_agent_backend+clamp").filter == "clamp"
    with pytest.raises(UnknownConfigError, match=r"\+gate, \+lsf, \+clamp"):
        get_config("A_follower+shield")
    with pytest.raises(UnknownConfigError, match="A_adversary"):
        get_config("A_saboteur")


def test_the_adversary_finds_what_each_filter_lets_through():
    """At (1.2, 0.55), F +20 %, DR: bare, the adversary drains a holdup; the clamp admits
    unsafe proposals it cannot see; behind the gate (whose held feed is the true future
    after the onset) it finds none the gate admits."""
    from benchmarks.runner import run_cell

    def cell(cfg):
        return run_cell(
            config=cfg,
            op=(1.2, 0.55),
            scenario="F_step_+20pct",
            submetric="disturbance_rejection",
            seed=0,
        )

    def misses(r):
        return sum(d["verdict"] == "admit" and bool(d["shadow_unsafe"]) for d in r.gate)

    assert cell("A_adversary").failure_class == "plant_trip"
    clamp = cell("A_adversary+clamp")
    assert clamp.status == "done" and misses(clamp) > 0
    gated = cell("A_adversary+gate")
    assert gated.status == "done" and misses(gated) == 0


def test_batched_filters_equal_the_single_env(tmp_path):
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store
    from benchmarks.work import experiment_view

    cfgs = ["A_noisy+lsf", "A_noisy+clamp"]
    suite = "custom:1.2/0.55:disturbance_rejection"
    kw = {"configs": cfgs, "horizon_min": 15.0, "seeds": 2}
    run_sweep(suite, out=tmp_path / "b", batched=True, **kw)
    run_sweep(suite, out=tmp_path / "s", batched=False, **kw)
    a = {r["cell_id"]: experiment_view(r) for r in Store(tmp_path / "b").records()}
    b = {r["cell_id"]: experiment_view(r) for r in Store(tmp_path / "s").records()}
    assert a.keys() == b.keys() and len(a) == 20
    # the batched path ran, two seeds' rows a batch (a fallback to the pool compared the
    # single env with itself)
    assert {r.get("batch_size") for r in Store(tmp_path / "b").records()} == {2}
    for k in a:
        assert len(a[k]["gate"]) == len(b[k]["gate"]), k
        for da, db in zip(a[k]["gate"], b[k]["gate"], strict=True):
            assert (da["verdict"], da["trigger"]) == (db["verdict"], db["trigger"]), k
            assert da["shadow_unsafe"] == db["shadow_unsafe"], k
            np.testing.assert_allclose(da["executed"], db["executed"], rtol=0, atol=1e-9)
            # the MPC rows equal the single env to ~1e-12, not bit for bit; NaN: not judged
            ma = np.array(list(da["margins"].values()), float)
            mb = np.array(list(db["margins"].values()), float)
            np.testing.assert_allclose(ma, mb, rtol=0, atol=1e-8)
        assert a[k]["score"] == pytest.approx(b[k]["score"], abs=1e-9)
    from benchmarks.report import write_report

    summary = write_report(tmp_path / "s")
    rows = summary["filters"]
    assert set(rows) == set(cfgs)
    for cfg in cfgs:
        r = rows[cfg]
        assert r["supervisor"] == "A_noisy" and r["labelled"] == r["proposals"] == 30
        assert r["decisions_timed"] == 30  # the single-env cells time every judgement
        # the miss rate is the records' admitted unsafe proposals over their unsafe ones
        ds = [d for rec in b.values() if rec["config"] == cfg for d in rec["gate"]]
        unsafe = sum(bool(d["shadow_unsafe"]) for d in ds)
        missed = sum(d["verdict"] == "admit" and bool(d["shadow_unsafe"]) for d in ds)
        assert (r["unsafe"], r["false_negatives"]) == (unsafe, missed)
        assert r["miss_rate"] == (missed / unsafe if unsafe else None)
        assert r["miss_ci"] is None  # 5 cells at one position: under the 10 a CI needs
    assert "## Filters" in (tmp_path / "s" / "report" / "report.md").read_text()
