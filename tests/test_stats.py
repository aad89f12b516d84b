"""The paper's statistics on synthetic records with known answers."""

import numpy as np
import pytest

from benchmarks.gate_stats import rate_cis
from benchmarks.paper_stats import (
    band,
    bootstrap_ratio,
    bucket_a,
    bucket_c,
    cohens_d,
    headline_p95,
    outcome_class,
    p95_failure_aware,
    per_op_p95,
)
from benchmarks.stats import summarize

ARMS = ("F_step_+20pct", "F_step_-20pct", "zF_step_+10pct", "zF_step_-10pct")


def rec(cfg, op, arm, seed, score, sub="target_acquisition", gate=None):
    return {
        "config": cfg,
        "F": op[0],
        "zF": op[1],
        "scenario": arm,
        "seed": seed,
        "score": score,
        "submetric": sub,
        "gate": gate or [],
        "status": "done",
        "failure_class": None,
    }


def test_bands_follow_the_analyzer():
    assert band(0.3, 0.45) == "strong" and band(0.5, 0.6) == "moderate"
    assert band(0.6, 0.8) == "ambiguous" and band(0.9, 1.1) == "fails"
    assert band(0.3, None) == "strong (point only)"  # no CI: said so


def test_headline_is_p95_of_per_op_p95():
    recs = [
        rec("X", (F, 0.5), a, 0, F * (i + 1)) for F in (1.0, 2.0, 3.0) for i, a in enumerate(ARMS)
    ]
    per_op = [np.percentile([F * (i + 1) for i in range(4)], 95) for F in (1.0, 2.0, 3.0)]
    assert headline_p95(recs, "X", "target_acquisition")["p95"] == pytest.approx(
        np.percentile(per_op, 95)
    )


def test_per_op_p95_averages_seeds_before_the_p95_over_arms():
    # two seeds far apart: pooling their scores (the regime map before) gives another P95
    scores = {0: [1.0, 2.0, 3.0, 4.0], 1: [9.0, 1.0, 1.0, 1.0]}
    recs = [rec("X", (1.0, 0.5), a, s, v[i]) for s, v in scores.items() for i, a in enumerate(ARMS)]
    recs.append(rec("X", (1.2, 0.5), ARMS[0], 0, float("inf")))  # a failed arm: +inf
    recs += [rec("X", (1.2, 0.5), a, s, 1.0) for a in ARMS[1:] for s in (0, 1)]
    got = per_op_p95(recs, "X", "target_acquisition")
    means = np.mean([scores[0], scores[1]], axis=0)
    assert got[1.0, 0.5] == pytest.approx(np.percentile(means, 95))
    assert got[1.0, 0.5] != pytest.approx(np.percentile(scores[0] + scores[1], 95))
    assert got[1.2, 0.5] == float("inf")
    h = headline_p95(recs, "X", "target_acquisition")
    assert h["p95_failure_aware"] == p95_failure_aware(list(got.values())) == float("inf")


def test_failure_aware_p95_counts_a_failure_as_infinite():
    assert p95_failure_aware([1.0, 2.0, 3.0]) == pytest.approx(np.percentile([1, 2, 3], 95))
    assert p95_failure_aware([*range(19), float("inf")]) == float("inf")  # 1 of 20 (5 %)
    assert np.isfinite(p95_failure_aware([*range(39), float("inf")]))  # 1 of 40: below P95
    ops = [(F, z) for F in (0.8, 0.9, 1.1, 1.2) for z in (0.45, 0.475, 0.525, 0.55)]
    recs = [rec("X", op, a, 0, 1.0 + i) for i, op in enumerate(ops) for a in ARMS]
    recs[-1]["score"] = float("inf")  # one arm failed at the last (hardest) OP
    h = headline_p95(recs, "X", "target_acquisition")
    assert (h["ops_finite"], h["ops"]) == (15, 16)
    assert np.isfinite(h["p95"]) and h["p95_failure_aware"] == float("inf")


def test_one_seed_has_no_ci_and_the_band_says_point_only():
    recs = [rec("C1", (1.0, 0.5), a, 0, 1.0) for a in ARMS]
    recs += [rec("C2", (1.0, 0.5), a, 0, 0.4) for a in ARMS]
    r = bootstrap_ratio(recs, num="C2", den="C1", submetric="target_acquisition")
    assert r["ratio"] == pytest.approx(0.4)
    assert r["ratio_ci"] is None and r["ci_note"] == "n/a (1 seed)" and r["B"] == 0
    assert r["band"] == "strong (point only)"


def test_paired_bootstrap_when_both_sides_ran_the_same_seeds():
    rng = np.random.default_rng(3)
    recs = []
    for s in range(8):
        common = rng.normal(0, 0.2)  # a seed effect both sides share
        recs += [rec("C2", (1.0, 0.5), a, s, 1.0 + common) for a in ARMS]
        recs += [rec("C3", (1.0, 0.5), a, s, 0.5 * (1.0 + common)) for a in ARMS]
    r = bootstrap_ratio(recs, num="C3", den="C2", submetric="target_acquisition", B=2000)
    assert r["paired"] and r["ratio"] == pytest.approx(0.5)
    assert r["ratio_ci"][1] - r["ratio_ci"][0] < 1e-9  # the shared seed effect cancels


def test_bootstrap_ratio_is_seed_level_and_reproducible():
    rng = np.random.default_rng(1)
    recs = [rec("C1", (1.0, 0.5), a, 0, 1.0) for a in ARMS]
    recs += [
        rec("C2", (1.0, 0.5), a, s, 0.4 + 0.05 * rng.standard_normal())
        for a in ARMS
        for s in range(10)
    ]
    a = bootstrap_ratio(recs, num="C2", den="C1", submetric="target_acquisition", B=2000)
    b = bootstrap_ratio(recs, num="C2", den="C1", submetric="target_acquisition", B=2000)
    assert a == b and a["seeds"] == 10 and a["ratio_ci"][0] < a["ratio"] < a["ratio_ci"][1]
    assert a["band"] == "strong"


GRID16 = [(F, z) for F in (0.8, 0.9, 1.1, 1.2) for z in (0.45, 0.475, 0.525, 0.55)]


def test_the_band_is_read_at_the_p95_of_the_per_op_upper_cis():
    """SPEC §6.4: the C2 value at the upper CI is the P95 over OPs of the per-OP upper-CI
    P95s (seed indices shared by an OP's arms), not the upper bound of the grid's P95: on
    this grid the latter reads 'strong' where the analyzer's statistic reads 'moderate'."""
    rng = np.random.default_rng(1)
    recs = [
        rec("C2", op, a, s, (1.0 + 0.1 * i + 0.05 * j) * rng.lognormal(0, 0.3))
        for i, op in enumerate(GRID16)
        for j, a in enumerate(ARMS)
        for s in range(10)
    ]
    recs += [rec("C1", op, a, 0, 6.7) for op in GRID16 for a in ARMS]
    r = bootstrap_ratio(recs, num="C2", den="C1", submetric="target_acquisition", B=4000)
    # the analyzer's statistic, computed here by hand: each OP's seed resamples
    g, M, uppers = np.random.default_rng(5), {}, []
    for x in recs:
        if x["config"] == "C2":
            M.setdefault((x["F"], x["zF"]), np.zeros((len(ARMS), 10)))[
                ARMS.index(x["scenario"]), x["seed"]
            ] = x["score"]
    for m in M.values():
        idx = g.integers(0, 10, (4000, 10))
        uppers.append(np.percentile(np.percentile(m[:, idx].mean(-1), 95, axis=0), 97.5))
    assert r["ratio_upper"] == pytest.approx(np.percentile(uppers, 95) / 6.7, rel=0.01)
    assert r["ratio_ci"][1] < 0.5 <= r["ratio_upper"] < 0.67  # the joint CI alone: strong
    assert r["band"] == "moderate"


def test_an_unfinished_sweep_gets_no_upper_bound_rather_than_a_nan_band():
    """One arm at one OP lacks seeds: a resample of only those gave NaN, and the band read
    NaN as 'fails' / 'ambiguous'."""
    recs = [
        rec("C2", op, a, s, 1.0 + 0.1 * i + 0.01 * s)
        for i, op in enumerate(GRID16)
        for a in ARMS
        for s in range(10)
        if not (i == 0 and a == ARMS[0] and s >= 2)
    ]
    recs += [rec("C1", op, a, 0, 6.0) for op in GRID16 for a in ARMS]
    r = bootstrap_ratio(recs, num="C2", den="C1", submetric="target_acquisition", B=500)
    assert r["ratio_upper"] is None and "seeds missing" in r["ci_note"]
    assert r["band"] == "strong (point only)"
    assert outcome_class({"target_acquisition": r}) == "n/a (no CI)"


def test_a_reference_that_never_finished_clears_nothing():
    c2 = [rec("C2", op, a, s, 1.0 + 0.1 * s) for op in GRID16 for a in ARMS for s in range(3)]
    failed = [rec("C0", op, a, 0, float("inf")) for op in GRID16 for a in ARMS]
    r = bootstrap_ratio(c2 + failed, num="C2", den="C0", submetric="target_acquisition")
    assert np.isnan(r["ratio"]) and r["ratio_ci"] is None  # was 0.0: "strong"
    assert r["band"] == "n/a (reference has no finite headline)"
    assert outcome_class({"target_acquisition": r}) == r["band"]
    # failed at 4 OPs: the band says the reference's OPs and clears nothing
    part = [
        rec("C0", op, a, 0, float("inf") if i < 4 else 6.0)
        for i, op in enumerate(GRID16)
        for a in ARMS
    ]
    r = bootstrap_ratio(c2 + part, num="C2", den="C0", submetric="target_acquisition", B=500)
    assert r["band"].endswith("(reference on 12/16 OPs)")
    assert outcome_class({"target_acquisition": r}) == "does_not_clear"


def test_cohens_d_sign_is_negative_when_the_first_is_lower():
    assert cohens_d([1.0, 1.1, 0.9], [2.0, 2.1, 1.9]) < 0


def test_pairwise_d_is_per_op_and_failures_are_not_dropped_from_one_side():
    from benchmarks.paper_stats import pairwise_d

    rng = np.random.default_rng(0)
    recs = []
    for i, op in enumerate(GRID16[:2]):
        for s in range(5):
            for a in ARMS:
                v = (1 + i) * 10 * (1 + 0.1 * rng.standard_normal())
                recs += [rec("U", op, a, s, v), rec("G", op, a, s, 0.5 * v)]
    recs[-1]["score"] = float("inf")  # the gated config failed one cell at the second OP
    d = pairwise_d(recs, {"G": "U"})
    first, second = (d[f"G vs U | target_acquisition | ({F:g}, {z:g})"] for F, z in GRID16[:2])
    assert first["d"] < -3 and first["n"] == [20, 20] and first["failed"] == [0, 0]
    assert np.isnan(second["d"]) and second["failed"] == [1, 0]


def test_bucket_a_and_c_and_the_decision_tree():
    nominal = [rec("C1", (1.0, 0.5), a, 0, 1.0, sub="nominal") for a in ARMS]
    nominal.append(rec("C1", (1.0, 0.5), "yD_track_+0p5pct", 0, 1.0, sub="nominal"))
    better = [rec("C2", (1.0, 0.5), a, s, 0.5, sub="nominal") for a in ARMS for s in range(5)]
    assert bucket_a(nominal + better, "C2", "C1")["bucket_a"]
    assert outcome_class({}, bucket_a(nominal + better, "C2", "C1")) == "Bucket A"
    close = [rec("C2", (1.0, 0.5), a, 0, 1.05, sub="nominal") for a in ARMS]
    close.append(rec("C2", (1.0, 0.5), "yD_setpoint_+0p5pct", 0, 1.0, sub="nominal"))
    miss = {
        "verdict": "admit",
        "trigger": None,
        "fast_fail": False,
        "no_op": False,
        "shadow_unsafe": True,
    }
    block = {
        "verdict": "block",
        "trigger": "y_D_upper_0.99",
        "fast_fail": True,
        "no_op": True,
        "shadow_unsafe": True,
    }
    # the gate caught 4 of 8 unsafe proposals (detection 0.5): Bucket C must fail
    gated = [rec("C3", (1.0, 0.5), a, 0, 1.0, sub="nominal", gate=[miss, block]) for a in ARMS]
    c = bucket_c(nominal + close + gated, gated="C3", ungated="C2", ref="C1", B=200)
    assert c["within_20pct"] and c["detection_rate"] == 0.5 and c["false_negatives"] == 4
    assert not c["rates_ok"] and not c["bucket_c"]
    # caught 58 of 62 over 12 grid positions (some better than others), every block
    # warranted: it passes
    cells = []
    for i in range(12):
        caught = [block] * (4 + i % 3)
        op = (0.8 + 0.04 * i, 0.5)
        cells.append(
            rec("C3", op, ARMS[i % 4], 0, 1.0, sub="nominal", gate=[*caught, miss])
            if i < 4
            else rec("C3", op, ARMS[i % 4], 0, 1.0, sub="nominal", gate=caught)
        )
    c = bucket_c(nominal + close + cells, gated="C3", ungated="C2", ref="C1", B=500)
    assert c["detection_rate"] > 0.85 and c["intercept_rate"] == 1.0
    assert c["rate_ci_low"]["detection"] > 0.7 and c["false_negatives"] == 4
    assert c["bucket_c"] and outcome_class({}, None, c) == "Bucket C"
    # the same cells on 4 positions, each run with three identical seeds: the seeds are not
    # independent draws of the grid, so no CI (the report's), and no Bucket C
    few = [
        {**r, "F": 1.0, "seed": s, "scenario": ARMS[i % 4]}
        for i, r in enumerate(cells[:4])
        for s in range(3)
    ]
    c = bucket_c(nominal + close + few, gated="C3", ungated="C2", ref="C1", B=500)
    assert c["rate_ci_low"] == {"intercept": None, "detection": None} and not c["bucket_c"]
    # three identical seeds of every cell are one draw of the grid: the same CI as one seed
    # (resampling cells, the bound rose with the copies: 0.743 against 0.6875 on such a case)
    one = bucket_c(nominal + close + cells, gated="C3", ungated="C2", ref="C1", B=500)
    copies = [{**r, "seed": s} for r in cells for s in range(3)]
    three = bucket_c(nominal + close + copies, gated="C3", ungated="C2", ref="C1", B=500)
    assert three["rate_ci_low"] == one["rate_ci_low"] and one["rate_ci_low"]["detection"]
    # the nominal aggregate averages seeds: three seeds of the reference's IAE are within
    thrice = [rec("C2", (1.0, 0.5), a, s, 1.0, sub="nominal") for a in ARMS for s in range(3)]
    thrice += [
        rec("C2", (1.0, 0.5), "yD_setpoint_+0p5pct", s, 1.0, sub="nominal") for s in range(3)
    ]
    assert bucket_c(nominal + thrice + cells, gated="C3", ungated="C2", ref="C1", B=200)[
        "within_20pct"
    ]
    # no shadow label: no rate, no Bucket C
    unlabelled = {**block, "shadow_unsafe": None}
    g = [rec("C3", (1.0, 0.5), a, 0, 1.0, sub="nominal", gate=[unlabelled]) for a in ARMS]
    c = bucket_c(nominal + close + g, gated="C3", ungated="C2", ref="C1", B=200)
    assert c["detection_rate"] is None and not c["bucket_c"]
    assert outcome_class(
        {"target_acquisition": {"band": "moderate"}, "disturbance_rejection": {"band": "fails"}}
    ) == ("Bucket B (target_acquisition)")


def test_outcome_only_for_supervisors_with_a_reference_and_both_references_named():
    recs = []
    for cfg, v in (("C0", 2.0), ("C1_x1", 1.0), ("C1", 1.0), ("C1_agent_backend", 0.5)):
        recs += [rec(cfg, (0.8, 0.45), a, 0, v) for a in ARMS]
    recs += [rec("RL", (0.8, 0.45), a, 0, 0.4) for a in ARMS]
    s = summarize(recs, B=200)
    assert set(s["outcome"]) == {"RL"}  # not C0, not the references
    assert {"bucket_a", "bucket_c", "outcome"} <= set(s)  # report.json's keys
    rows = {r["kind"]: r for r in s["ratios"]["RL"] if r["submetric"] == "target_acquisition"}
    assert rows["paper"]["reference"] == "C1_x1" and rows["paper"]["ratio"] == pytest.approx(0.4)
    assert rows["same backend"]["reference"] == "C1_agent_backend"
    assert rows["same backend"]["ratio"] == pytest.approx(0.8)
    assert rows["paper"]["reference_backend"] == "mpc:paper_c1_reused×1"
    assert rows["same backend"]["backend"] == rows["same backend"]["reference_backend"]
    assert s["outcome"]["RL"] == {
        "paper": "n/a (no CI: 1 seed)",
        "same backend": "n/a (no CI: 1 seed)",
    }


def _store(tmp_path, records):
    """A sweep directory holding ``records`` (one group file per config and seed)."""
    from benchmarks import Store

    st = Store.open(tmp_path / "s", sweep={"suite": "synthetic", "configs": [], "seeds": 3})
    by = {}
    for r in records:
        by.setdefault(f"{r['config']}__seed{r['seed']}", []).append(
            {**r, "cell_id": f"{r['config']}__{r['scenario']}__seed{r['seed']}", "steps": 12}
        )
    for gid, rs in by.items():
        st.commit(gid, {"records": rs, "traj": {}})
    return tmp_path / "s"


@pytest.mark.parametrize("seeds", [1, 3])
def test_report_cis_follow_the_seeds_and_md_matches_json(tmp_path, seeds):
    import json

    from benchmarks.report import fmt, write_report

    rng = np.random.default_rng(7)
    recs = []
    for cfg, v in (("C1_x1", 1.0), ("C1", 1.0), ("C1_agent_backend", 0.5)):
        recs += [rec(cfg, (0.8, 0.45), a, 0, v) for a in ARMS]
    recs += [
        rec("C2_v2", (0.8, 0.45), a, s, 0.3 + 0.05 * rng.random())
        for a in ARMS
        for s in range(seeds)
    ]
    root = _store(tmp_path, recs)
    summary = write_report(root)
    md = (root / "report" / "report.md").read_text()
    data = json.loads((root / "report" / "report.json").read_text())
    row = next(r for r in data["ratios"]["C2_v2"] if r["kind"] == "paper")
    assert row["ratio"] == summary["ratios"]["C2_v2"][0]["ratio"]
    assert f"| {fmt(row['ratio'])} |" in md
    if seeds == 1:
        assert "n/a (1 seed)" in md and row["ratio_ci"] is None
        assert "[" not in md.split("## Ratios")[1].split("\n## ")[0]  # no CI anywhere
    else:
        lo, hi = row["ratio_ci"]
        assert lo < row["ratio"] < hi and row["B"] == 10_000
        assert f"[{fmt(lo)}, {fmt(hi)}]" in md
        assert "B = 10000" in md and "scipy.stats.bootstrap" in md


def test_gate_rate_cis_resample_grid_positions_not_replicated_seeds():
    # 12 positions, each with a different mix of missed and caught unsafe proposals
    rng = np.random.default_rng(3)
    ops = [(0.8 + 0.1 * i, 0.5) for i in range(12)]

    def decisions(k):
        return [{"verdict": "admit", "shadow_unsafe": True}] * k + [
            {"verdict": "block", "shadow_unsafe": True}
        ] * (4 - k)

    misses = rng.integers(0, 5, len(ops))
    one = [
        rec("G", op, ARMS[0], 0, 1.0, gate=decisions(k)) for op, k in zip(ops, misses, strict=True)
    ]
    # seeds 1, 2 replicate seed 0 exactly (a deterministic supervisor on the exact column)
    three = [{**r, "seed": s} for s in range(3) for r in one]
    assert rate_cis(three) == rate_cis(one)
    # as independent cells, the copies would have narrowed the interval: the bug this avoids
    as_cells = [{**r, "scenario": f"{r['scenario']}#{r['seed']}"} for r in three]
    lo1, hi1 = rate_cis(one)["miss_ci"]
    lo3, hi3 = rate_cis(as_cells)["miss_ci"]
    assert hi3 - lo3 < 0.8 * (hi1 - lo1)
    # a handful of positions (one OP's arms) gets no interval at all
    assert rate_cis(one[:5])["miss_ci"] is None
    # nor do 9 positions with an unsafe proposal among many with none (nothing to resample)
    quiet = [
        rec("G", (2.0 + 0.1 * i, 0.5), ARMS[0], 0, 1.0, gate=[{"verdict": "admit"}])
        for i in range(30)
    ]
    assert rate_cis(one[:9] + quiet)["miss_ci"] is None
    assert rate_cis(one[:10] + quiet)["miss_ci"] is not None


def test_without_exact_cells_the_conditions_are_not_pooled():
    """analyzer cells all 1.0, robust cells all 10.0 at the same places: the main tables
    are one condition's (pooled, the robust cells overwrote the analyzer ones: P95 10.0)."""
    recs = []
    for cond, v in (("analyzer", 1.0), ("robust", 10.0)):
        recs += [
            {**rec("C2", op, a, s, v), "condition": cond}
            for op in GRID16[:4]
            for a in ARMS
            for s in range(2)
        ]
    out = summarize(recs, B=200)
    assert out["main_condition"].startswith("analyzer")
    assert out["headline"]["C2"]["target_acquisition"]["p95"] == 1.0
    assert out["per_scenario"]["target_acquisition"]["C2"][ARMS[0]]["n"] == 8  # not 16
    heads = {
        c: t["C2"]["headline"]["target_acquisition"]["p95"] for c, t in out["conditions"].items()
    }
    assert heads == {"analyzer": 1.0, "robust": 10.0}


def test_llm_usage_holds_a_cycle_with_its_revisions_against_the_period():
    """The feedback lever logs each revision as a row under its cycle: counted as cycles of
    their own they made a 300-s cycle read 100 s (a third of the period)."""
    from benchmarks.usage import llm_usage

    def row(cycle, s):
        return {"cycle": cycle, "prompt_tokens": 200, "completion_tokens": 100, "latency_s": s}

    rec = {
        "prompt_tokens": 800,
        "completion_tokens": 400,
        "llm_cycles": [row(0, 100.0), row(0, 100.0), row(0, 100.0), row(1, 10.0)],
    }
    u = llm_usage([rec])
    assert u["cycles"] == 2 and u["llm_s_per_cycle"]["max"] == 300.0
    assert u["tokens_per_cycle"]["max"] == 900
    assert u["llm_p95_fraction_of_period"] == pytest.approx(np.percentile([300, 10], 95) / 300)
