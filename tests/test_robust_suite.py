"""The robust16 suite: conditions in cell ids, seeds off the exact column, per-condition
report tables; and the Minari export of a headline16 sweep round-trips."""

from __future__ import annotations

import pytest

from benchmarks.cells import (
    CONDITIONS,
    UnknownConditionError,
    condition_kwargs,
    default_seeds,
    suite_groups,
)


def test_robust16_runs_every_condition_and_seeds_off_the_exact_column():
    groups = suite_groups("robust16", ["C0"], default_seeds("robust16"))
    by = {c: [g for g in groups if g.condition == c] for c in CONDITIONS}
    assert len(by["exact"]) == 32  # deterministic on the exact column: one seed
    assert len(by["analyzer"]) == len(by["robust"]) == 96
    ids = [c.id for g in groups for c in g.cells()]
    assert len(ids) == len(set(ids)) == 224 * 5
    assert all("__cond=" not in g.id for g in by["exact"])  # earlier sweeps resume unchanged
    assert all(g.id.endswith("__cond=robust") for g in by["robust"])


def test_conditions_map_to_env_settings():
    assert condition_kwargs("exact", "pid") == {}
    pid = condition_kwargs("analyzer", "pid")["measurement"]
    mpc = condition_kwargs("analyzer", "mpc")["measurement"]
    assert pid.regulatory == "analyzer" and mpc.regulatory == "true"
    assert pid.noise_std == (5e-4, 2e-4) and pid.dead_time_min == 2.0
    assert condition_kwargs("robust", "mpc")["plant_params"] == "random"
    with pytest.raises(UnknownConditionError, match="exact, analyzer, robust"):
        condition_kwargs("foggy", "pid")
    with pytest.raises(UnknownConditionError):
        suite_groups("headline16", ["C0"], conditions=("foggy",))


def test_a_sweep_over_conditions_reports_each_on_its_own(tmp_path):
    from benchmarks.report import write_report
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store

    out = tmp_path / "r"
    run_sweep(
        "custom:1.2/0.55:disturbance_rejection",
        configs=["C1_agent_backend", "C1_agent_backend+gate"],
        out=out,
        horizon_min=10.0,
        conditions=("exact", "analyzer"),
    )
    recs = Store(out).records()
    assert {r.get("condition", "exact") for r in recs} == {"exact", "analyzer"}
    assert len(recs) == 20
    noisy = [r for r in recs if r.get("condition") == "analyzer"]
    # the supervisor's observations come from the analyzers; the IAE from the true plant
    assert all(r["status"] == "done" for r in noisy if "+gate" not in r["config"])
    summary = write_report(out)
    assert set(summary["conditions"]) == {"exact", "analyzer"}
    assert summary["conditions"]["analyzer"]["C1_agent_backend"]["cells"] == 5
    gate = summary["conditions"]["analyzer"]["C1_agent_backend+gate"]["gate"]
    assert gate["labelled"] == gate["proposals"] > 0
    # the paper's tables are on the exact column's cells only
    per = summary["per_scenario"]["disturbance_rejection"]
    assert per and all(len(v) for v in per.values())
    # one cell per (scenario, arm) at one seed: 2 if the analyzer's cells were pooled in
    assert all(v["n"] == 1 for arms in per.values() for v in arms.values())
    md = (out / "report" / "report.md").read_text()
    assert "## Conditions" in md and "| analyzer | C1_agent_backend |" in md


def test_robust_cells_record_their_drawn_plant_and_the_report_names_it(tmp_path):
    from benchmarks.report import fmt, write_report
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store
    from columna_gym import PlantParameters

    out = tmp_path / "p"
    run_sweep(
        "custom:1.2/0.55:disturbance_rejection",
        configs=["C1_agent_backend"],
        out=out,
        seeds=2,
        horizon_min=10.0,
        conditions=("robust",),
    )
    recs = Store(out).records()
    assert len(recs) == 10 and all("plant_params" in r for r in recs)
    by_seed = {
        s: {tuple(r["plant_params"].items()) for r in recs if r["seed"] == s} for s in (0, 1)
    }
    # one draw per seed (the env's RNG at reset), met by every cell of it; seeds differ
    assert len(by_seed[0]) == len(by_seed[1]) == 1 and by_seed[0] != by_seed[1]
    nominal = PlantParameters().as_dict()
    assert all(r["plant_params"] != nominal for r in recs)
    summary = write_report(out)
    assert set(summary["plants"]) == {0, 1}
    md = (out / "report" / "report.md").read_text()
    r0 = recs[0]
    assert f"- seed {r0['seed']}: alpha {fmt(r0['plant_params']['alpha'])}, tau_L " in md
