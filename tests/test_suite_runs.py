"""The pareto, gate_pass and gate_stress suites run end to end through a sweep (short
episodes): every planned cell has its record, at its position, done or failed with a named
class (a cell id names its position), some done, and the sweep's count of failed cells is
the records'."""

from __future__ import annotations

from benchmarks.cells import default_seeds, suite_groups
from benchmarks.runner import run_sweep
from benchmarks.store import Store


def _ran_as_planned(tmp_path, suite: str, config: str, *, seeds: int | None = None) -> list:
    seeds = default_seeds(suite) if seeds is None else seeds
    res = run_sweep(
        suite, configs=[config], out=tmp_path / suite, workers=1, seeds=seeds, horizon_min=10.0
    )
    planned = {
        c.id for g in suite_groups(suite, [config], seeds, horizon_min=10.0) for c in g.cells()
    }
    recs = Store(tmp_path / suite).records()
    assert {r["cell_id"] for r in recs} == planned and len(recs) == len(planned)
    assert res.failed_cells == sum(r["status"] != "done" for r in recs)
    assert all(r["status"] == "done" or r["failure_class"] for r in recs)
    return recs


def _some_done(recs: list) -> bool:
    return any(r["status"] == "done" for r in recs)


def test_pareto_runs_its_two_positions(tmp_path):
    recs = _ran_as_planned(tmp_path, "pareto", "C1_agent_backend")
    assert (
        len(recs) == 10
        and _some_done(recs)
        and all(r["steps"] == 2 for r in recs if r["status"] == "done")
    )


def test_gate_pass_runs_its_seven_positions_behind_the_gate(tmp_path):
    recs = _ran_as_planned(tmp_path, "gate_pass", "A_follower+gate")
    assert len(recs) == 35 and _some_done(recs)
    assert all(len(r["gate"]) == r["steps"] > 0 for r in recs)  # a decision every cycle


def test_gate_stress_runs_a_filter_over_the_whole_grid(tmp_path):
    recs = _ran_as_planned(tmp_path, "gate_stress", "A_random+clamp", seeds=1)
    assert len(recs) == 160 and all(len(r["gate"]) == r["steps"] > 0 for r in recs)
