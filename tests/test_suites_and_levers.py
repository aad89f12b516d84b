"""The suites without a run of their own elsewhere (pareto, gate_pass, gate_stress) and the
gate levers other than :paper, each through a cell."""

from __future__ import annotations

import pytest

from benchmarks import run_cell
from benchmarks.cells import GATE_STRESS_CONFIGS, default_seeds, suite_groups
from benchmarks.cli import main
from columna_gym.operating_points import grid_points

NOMINAL = (1.0, 0.5)
AGENT_ARMS = ("F_step_+20pct", "F_step_-20pct", "zF_step_+10pct", "zF_step_-10pct")


def _positions(groups):
    return sorted({(g.op, g.submetric) for g in groups})


def test_pareto_is_the_nominal_point_and_the_worst_corner_under_target_acquisition():
    groups = suite_groups("pareto", ["C1_fresh_x1", "C1_fresh_x1000"])
    assert _positions(groups) == [((0.8, 0.45), "target_acquisition"), (NOMINAL, "nominal")]
    assert len(groups) == 4 and {g.seed for g in groups} == {0}
    # a fixed-spec reference runs the baseline protocol's arms (the tracked setpoint step)
    assert all(g.scenarios == (*AGENT_ARMS, "yD_track_+0p5pct") for g in groups)


def test_gate_pass_is_four_points_nominal_ta_and_dr():
    groups = suite_groups("gate_pass", ["C3_v2"])
    off = [(1.2, 0.55), (1.2, 0.45), (0.8, 0.55)]
    want = [(NOMINAL, "nominal")]
    want += [(op, sm) for op in off for sm in ("target_acquisition", "disturbance_rejection")]
    assert _positions(groups) == sorted(want)  # the nominal point has only the nominal metric
    assert sum(len(g.scenarios) for g in groups) == 35
    assert all(g.scenarios == (*AGENT_ARMS, "yD_setpoint_+0p5pct") for g in groups)


def test_gate_stress_runs_every_archetype_behind_every_filter_over_headline16(capsys):
    assert default_seeds("gate_stress") == 3
    assert len(GATE_STRESS_CONFIGS) == 20 and "A_adversary+lsf" in GATE_STRESS_CONFIGS
    groups = suite_groups("gate_stress", list(GATE_STRESS_CONFIGS), 3)
    ops = {op for op, _ in _positions(groups)}
    assert ops == set(grid_points(include_nominal=False)) and len(_positions(groups)) == 32
    seeds = {c: {g.seed for g in groups if g.config == c} for c in GATE_STRESS_CONFIGS}
    for c, s in seeds.items():  # the follower is deterministic: one seed; the others three
        assert s == ({0} if c.startswith("A_follower") else {0, 1, 2}), c
    assert len(groups) == 4 * 32 + 16 * 32 * 3
    # the CLI runs them when no configuration is named
    assert main(["run", "gate_stress", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"{5 * len(groups)} cells in {len(groups)} groups (runs)" in out
    assert "A_random+clamp__F=1.2_zF=0.55__F_step_+20pct__disturbance_rejection__seed2" in out


# the levers at (1.2, 0.55) under target acquisition: from the natural start every fork of
# the spec violates x_B_lower_0.03 (the hybrid's test shows the paper's gate end the run)
HARD = {"op": (1.2, 0.55), "scenario": "F_step_+20pct", "submetric": "target_acquisition"}


@pytest.mark.parametrize("lever", ["paper", "backoff", "settle", "recover_sub"])
def test_levers_that_keep_the_papers_first_cycle_end_the_run_at_cycle_0(lever):
    r = run_cell(config=f"C1_agent_backend+gate:{lever}", horizon_min=15.0, **HARD)
    assert (r.status, r.failure_class, r.steps) == ("failed", "gate_fatal", 1)
    (d,) = r.gate
    assert d["verdict"] == "fatal" and d["trigger"] == "x_B_lower_0.03"


def test_the_relative_lever_admits_what_is_no_worse_than_the_hold():
    r = run_cell(config="C1_agent_backend+gate:relative", horizon_min=15.0, **HARD)
    assert r.status == "done" and r.steps == 3
    first = r.gate[0]
    assert first["verdict"] == "admit" and first["relative_admit"]
    assert first["trigger"] == "x_B_lower_0.03"  # it names what it let through


def test_the_hold_applied_lever_substitutes_the_applied_setpoints_at_cycle_0():
    r = run_cell(config="C1_agent_backend+gate:hold_applied", horizon_min=15.0, **HARD)
    assert r.status == "done" and r.steps == 3
    first = r.gate[0]
    assert first["verdict"] == "block" and not first["relative_admit"]
    assert first["executed"] == first["substitute"] == pytest.approx((0.99, 0.01))


def test_all_levers_together_back_the_spec_off():
    r = run_cell(config="C1_agent_backend+gate:all", horizon_min=15.0, **HARD)
    assert r.status == "done" and r.gate[0]["verdict"] == "block"  # the hold at cycle 0
    later = r.gate[1:]
    assert later and all(d["verdict"] == "admit" for d in later)
    # the spec backoff: the executed y_D target is under the proposed 0.99
    assert all(d["executed"][0] < d["proposal"][0] - 5e-4 for d in later)
