"""The regime-aware hybrid (C4) and the relative admission lever of the gate."""

from __future__ import annotations

import numpy as np
import pytest

from columna_gym.env import ColumnAEnv
from gate import CounterfactualGate
from supervisors.hybrid import RegimeSettings, regime_measures

SPEC = np.array([0.99, 0.01], np.float32)


def test_relative_admission_lets_the_spec_supervise_an_off_spec_start():
    """At (1.2, 0.55) from the natural start every fork violates: the paper's gate ends the
    run at cycle 0; the relative rule admits the spec (its fork is the hold's) and names
    what it let through."""
    kw = {"op": (1.2, 0.55), "submetric": "target_acquisition"}
    paper = CounterfactualGate(ColumnAEnv(**kw))
    paper.reset(seed=0)
    *_, term, _, info = paper.step(SPEC)
    assert term and info["gate"]["verdict"] == "fatal"
    rel = CounterfactualGate(ColumnAEnv(**kw), relative=True)
    rel.reset(seed=0)
    steps = 0
    while True:
        *_, term, trunc, info = rel.step(SPEC)
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and steps == 12
    first = rel.decisions[0]
    assert first.verdict == "admit" and first.relative_admit and first.trigger is not None
    assert rel.summary()["relative_admits"] >= 1 and rel.summary()["run_fatal"] == 0


def test_the_batched_gate_applies_the_relative_rule_as_the_single_gate():
    from columna_gym.vector import ColumnAVectorEnv
    from gate import BatchedCounterfactualGate

    ops = [(1.2, 0.55), (0.8, 0.45), (1.0, 0.5)]
    subs = ["target_acquisition", "target_acquisition", "nominal"]
    bg = BatchedCounterfactualGate(ColumnAVectorEnv(3), relative=True)
    bg.reset(seed=0, options={"op": ops, "submetric": subs})
    singles = []
    for op, sm in zip(ops, subs, strict=True):
        g = CounterfactualGate(ColumnAEnv(op=op, submetric=sm), relative=True)
        g.reset(seed=0)
        singles.append(g)
    for _ in range(3):
        _, _, _, _, info = bg.step(np.tile(SPEC, (3, 1)))
        for i, g in enumerate(singles):
            *_, si = g.step(SPEC)
            a, b = si["gate"], info["gate"][i]
            assert (a["verdict"], a["relative_admit"], a["trigger"]) == (
                b["verdict"],
                b["relative_admit"],
                b["trigger"],
            )
    assert any(d.relative_admit for g in bg.gates for d in g.decisions)


def test_a_persistent_offset_is_counted_afresh_after_a_hand_back(monkeypatch):
    """Three cycles off the band hand over, two in it hand back; then one cycle off is not
    a persistent offset (the count from before the hand-over fired it)."""
    import supervisors.hybrid as hybrid
    from supervisors.fixed import ConstantSetpoint

    monkeypatch.setattr(hybrid, "obs_measures", lambda obs: (0.0, 0.0))  # the offset alone
    spec = (0.99, 0.01)
    hy = hybrid.HybridSupervisor(expert=ConstantSetpoint(spec), local=ConstantSetpoint(spec))
    hy.reset(seed=0, info={})
    band = RegimeSettings().offset_band
    for e in (0.0, 1.2 * band, 1.2 * band, 1.2 * band, 0.4 * band, 0.4 * band, 1.2 * band):
        obs = np.zeros(15, np.float32)
        obs[:2] = (spec[0] - e, spec[1])
        hy.act(obs, {"next_target": spec})
    assert [(s["cycle"], s["to"]) for s in hy.switches] == [(3, "expert"), (5, "local")]
    assert hy.switches[0]["reason"].startswith("persistent_offset")


def test_detector_defaults_are_the_training_points_calibration():
    """The defaults are the calibration's (1.25 × the largest measures along the training
    points' DR episodes); the calibration's first cycles are re-measured here."""
    from columna_gym.operating_points import compute_operating_point
    from supervisors.hybrid import CALIBRATION
    from supervisors.rl import training_ops

    s = RegimeSettings()
    assert s.drift_threshold == pytest.approx(1.25 * CALIBRATION["max_drift"], abs=1e-4)
    assert s.cond_threshold == pytest.approx(1.25 * CALIBRATION["max_cond"], abs=0.1)
    assert s.offset_band == pytest.approx(1.25 * CALIBRATION["max_offset"], abs=1e-5)
    assert CALIBRATION["cycles"] == 12 * 5 * 12 and "training_ops" in CALIBRATION["population"]
    from columna_gym import ColumnA

    col = ColumnA()
    F, zF = training_ops(12, seed=0)[0]
    opt = compute_operating_point(col, F, zF)  # a pre-stage: drift and cond under the max
    d, c = regime_measures(F=F, zF=zF, LT=opt.LT_star, VB=opt.VB_star)
    assert 0 < d <= CALIBRATION["max_drift"] and c <= CALIBRATION["max_cond"]
    assert 143 <= c <= 151  # SPEC §2.5: cond(G_mv) at a pre-stage, about 143–151
    d_nom, c_nom = regime_measures(F=1.0, zF=0.5, LT=2.70629, VB=3.20629)
    assert d_nom < 1e-3  # nominal: no drift
    assert c_nom == pytest.approx(145.5, rel=1e-3)  # SPEC §1.6: cond(G_mv) at nominal


def test_hybrid_at_nominal_never_calls_the_llm_and_equals_the_spec(closed_url):
    """Its endpoint refuses every connection: one call would fail the cell."""
    from benchmarks import run_cell
    from conftest import llm_spec

    kw = {"op": (1.0, 0.5), "scenario": "F_step_+20pct", "submetric": "nominal"}
    hyb = run_cell(config="C4_v2", endpoint=llm_spec(closed_url), **kw)
    spec = run_cell(config="C1_agent_backend", **kw)
    assert hyb.status == "done" and hyb.llm_requests == 0 and hyb.expert_cycles == 0
    assert hyb.hybrid_switches == []
    assert hyb.iae == pytest.approx(spec.iae, abs=1e-12)


@pytest.mark.integration
@pytest.mark.xdist_group("llm")
def test_hybrid_hands_over_at_a_far_off_nominal_start_and_completes(llm_server):
    from benchmarks import run_cell
    from conftest import llm_spec

    r = run_cell(
        config="C4_v2",
        endpoint=llm_spec(llm_server.base_url),
        op=(0.8, 0.45),
        scenario="F_step_+20pct",
        submetric="target_acquisition",
        horizon_min=5.0,
    )
    assert r.status == "done" and r.steps == 1
    assert r.hybrid_switches[0]["to"] == "expert"
    assert r.hybrid_switches[0]["reason"] == "off_spec_start"
    assert r.expert_cycles >= 1 and r.llm_requests >= 1
    assert all(d["verdict"] != "fatal" for d in r.gate)
