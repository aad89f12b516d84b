"""The paper's statistics on synthetic records with known answers."""

import numpy as np
import pytest

from benchmarks.stats import (
    band,
    bootstrap_ratio,
    bucket_a,
    bucket_c,
    cohens_d,
    headline_p95,
    outcome_class,
)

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


def test_headline_is_p95_of_per_op_p95():
    recs = [
        rec("X", (F, 0.5), a, 0, F * (i + 1)) for F in (1.0, 2.0, 3.0) for i, a in enumerate(ARMS)
    ]
    per_op = [np.percentile([F * (i + 1) for i in range(4)], 95) for F in (1.0, 2.0, 3.0)]
    assert headline_p95(recs, "X", "target_acquisition")["p95"] == pytest.approx(
        np.percentile(per_op, 95)
    )


def test_bootstrap_ratio_is_seed_level_and_reproducible():
    rng = np.random.default_rng(1)
    recs = [rec("C1", (1.0, 0.5), a, 0, 1.0) for a in ARMS]
    recs += [
        rec("C2", (1.0, 0.5), a, s, 0.4 + 0.05 * rng.standard_normal())
        for a in ARMS
        for s in range(10)
    ]
    a = bootstrap_ratio(recs, "C2", "C1", "target_acquisition", B=2000)
    b = bootstrap_ratio(recs, "C2", "C1", "target_acquisition", B=2000)
    assert a == b and a["seeds"] == 10 and a["ratio_ci"][0] < a["ratio"] < a["ratio_ci"][1]
    assert a["band"] == "strong"


def test_cohens_d_sign_is_negative_when_the_first_is_lower():
    assert cohens_d([1.0, 1.1, 0.9], [2.0, 2.1, 1.9]) < 0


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
    gated = [rec("C3", (1.0, 0.5), a, 0, 1.0, sub="nominal", gate=[miss, block]) for a in ARMS]
    c = bucket_c(nominal + close + gated, "C3", "C2", "C1", B=200)
    assert c["within_20pct"] and c["rates_ok"] and c["false_negatives"] == 4 and c["bucket_c"]
    assert outcome_class({}, None, c) == "Bucket C"
    assert outcome_class(
        {"target_acquisition": {"band": "moderate"}, "disturbance_rejection": {"band": "fails"}}
    ) == ("Bucket B (target_acquisition)")
