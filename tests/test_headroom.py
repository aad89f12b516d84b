"""Headroom statistics (benchmarks.headroom) and the report's Headroom section, on synthetic
records and on a small real sweep."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from benchmarks import run_sweep
from benchmarks.headroom import BEAT_REL, headroom
from benchmarks.report import fmt, headroom_section, write_report

OPS = [(0.8, 0.45), (1.2, 0.55), (0.8, 0.55)]
ARMS = ("F_step_+20pct", "zF_step_-10pct")
SUBS = ("target_acquisition", "disturbance_rejection")


def _records(iae_of, configs, seeds=(0,)) -> list[dict]:
    """One record per (config, OP, arm, sub-metric, seed), IAE from ``iae_of(config, cell,
    seed)`` (None: a failed cell)."""
    out = []
    for c in configs:
        for F, zF in OPS:
            for sc in ARMS:
                for sm in SUBS:
                    for s in seeds:
                        v = iae_of(c, (F, zF, sc, sm), s)
                        out.append(
                            {
                                "config": c,
                                "F": F,
                                "zF": zF,
                                "scenario": sc,
                                "submetric": sm,
                                "seed": s,
                                "status": "done" if v is not None else "failed",
                                "iae": v if v is not None else math.inf,
                            }
                        )
    return out


def _spec(cell) -> float:
    F, zF, sc, sm = cell
    return 0.1 + F * zF + (0.05 if sm == "target_acquisition" else 0.0) + 0.01 * len(sc)


def test_zero_headroom_shows_no_headroom_and_no_capture_ratio():
    rec = _records(
        lambda c, k, s: _spec(k) if c != "RL_unconstrained" else 0.5 * _spec(k),
        ["C1_agent_backend", "ORACLE", "RL_unconstrained"],
    )
    hr = headroom(rec, B=50)
    b = hr["backends"]["mpc:paper_agent"]
    assert len(b["no_headroom"]) == len(OPS) * len(ARMS) * len(SUBS)
    for sm in SUBS:
        row = b["configs"]["RL_unconstrained"][sm]
        assert row["captured"] is None and row["score"] is None and row["note"] == "no headroom"
    text = "\n".join(headroom_section(hr))
    assert "| RL_unconstrained | target acquisition | no headroom |" in text
    # the oracle is beaten everywhere by the half-IAE config, each cell named
    assert len(hr["beaten"]) == 12 and {r["config"] for r in hr["beaten"]} == {"RL_unconstrained"}


def test_capture_is_the_pooled_fraction_of_the_headroom_with_a_ci_over_ops_and_seeds():
    # the oracle halves the spec's IAE; RL captures 30 % of it (+ a seed-dependent wiggle)
    def iae(c, k, s):
        spec = _spec(k)
        return {
            "C1_agent_backend": spec,
            "ORACLE": 0.5 * spec,
            "RL": spec - (0.3 + 0.02 * (s - 1)) * 0.5 * spec,
        }[c]

    rec = _records(iae, ["C1_agent_backend", "ORACLE", "RL"], seeds=(0, 1, 2))
    hr = headroom(rec, B=200)
    b = hr["backends"]["mpc:paper_agent"]
    assert b["no_headroom"] == [] and not hr["beaten"]
    for sm in SUBS:
        row = b["configs"]["RL"][sm]
        assert row["score"] == pytest.approx(30.0, abs=1e-9)
        lo, hi = row["score_ci"]
        assert lo <= 30.0 <= hi and lo < hi and hi - lo < 5.0
        assert b["summary"][sm]["relative"] == pytest.approx(0.5)
    assert hr["checked"]["ORACLE"] == {"C1_agent_backend": 36, "RL": 36}


def test_failed_cells_make_capture_minus_infinity_and_are_counted():
    def iae(c, k, s):
        if c == "A_follower" and k[:2] == OPS[0] and k[2] == ARMS[0]:
            return None
        return {"C1_agent_backend": 1.0, "ORACLE": 0.5, "A_follower": 0.9}[c]

    rec = _records(iae, ["C1_agent_backend", "ORACLE", "A_follower"])
    row = headroom(rec, B=50)["backends"]["mpc:paper_agent"]["configs"]["A_follower"]
    for sm in SUBS:
        assert row[sm]["captured"] == -math.inf and row[sm]["failed_cells"] == 1
        assert row[sm]["captured_finite"] == pytest.approx(0.2)
    text = "\n".join(headroom_section(headroom(rec, B=50)))
    assert "| A_follower | target acquisition | −∞ | [−∞, " in text


def test_near_zero_headroom_cells_are_named_and_left_out():
    def iae(c, k, s):
        spec = _spec(k)
        tiny = k[:2] == OPS[1]  # no headroom at this OP: 1e-5 of the spec's IAE
        o = spec * (1 - 1e-5) if tiny else 0.5 * spec
        return {"C1_agent_backend": spec, "ORACLE": o, "RL": spec * 2 if tiny else o}[c]

    b = headroom(_records(iae, ["C1_agent_backend", "ORACLE", "RL"]), B=50)["backends"]
    b = b["mpc:paper_agent"]
    assert len(b["no_headroom"]) == len(ARMS) * len(SUBS)
    assert all("F=1.2 zF=0.55" in c for c in b["no_headroom"])
    for sm in SUBS:  # the doubled IAE where there is no headroom does not count
        assert b["configs"]["RL"][sm]["score"] == pytest.approx(100.0)
        assert b["configs"]["RL"][sm]["excluded_no_headroom"] == len(ARMS)
        assert b["maps"][sm]["captured"]["RL"]["1.2/0.55"] is None


def test_the_safe_oracle_is_checked_against_gated_configs_only():
    def iae(c, k, s):
        return {
            "C1_agent_backend": 1.0,
            "ORACLE": 0.4,
            "ORACLE_safe": 0.6,
            "RL": 0.5,  # ungated, below the safe oracle: no flaw
            "C1_agent_backend+gate:hold_applied": 0.6 * (1 - 10 * BEAT_REL),
        }[c]

    rec = _records(iae, ["C1_agent_backend", "ORACLE", "ORACLE_safe", "RL",
                         "C1_agent_backend+gate:hold_applied"])  # fmt: skip
    hr = headroom(rec, B=50)
    assert {(r["oracle"], r["config"]) for r in hr["beaten"]} == {
        ("ORACLE_safe", "C1_agent_backend+gate:hold_applied")
    }
    assert set(hr["checked"]["ORACLE_safe"]) == {"C1_agent_backend+gate:hold_applied"}


def test_pi_configs_of_another_protocol_are_not_normalized_against_c0():
    rec = _records(lambda c, k, s: {"C0": 1.0, "ORACLE_pid": 0.5, "C2_pid": 0.7}[c],
                   ["C0", "ORACLE_pid", "C2_pid"])  # fmt: skip
    b = headroom(rec, B=50)["backends"]["pid"]
    assert b["configs"] == {} and "protocol agent" in b["not_comparable"]["C2_pid"]


def test_a_sweep_report_carries_the_same_headroom_numbers_in_md_and_json(tmp_path):
    run_sweep(
        "custom:1.2/0.55:disturbance_rejection",
        configs=["C1_agent_backend", "ORACLE", "A_follower"],
        out=tmp_path / "s",
        workers=1,
        horizon_min=10.0,
    )
    write_report(tmp_path / "s")
    js = json.loads((tmp_path / "s" / "report" / "report.json").read_text())
    md = (tmp_path / "s" / "report" / "report.md").read_text()
    b = js["headroom"]["backends"]["mpc:paper_agent"]
    assert "## Headroom" in md and b["oracle"] == "ORACLE"
    row = b["configs"]["A_follower"]["disturbance_rejection"]
    assert row["score"] is not None
    assert f"| A_follower | disturbance rejection | {fmt(row['score'])} |" in md
    s = b["summary"]["disturbance_rejection"]
    assert f"{fmt(s['headroom'])} | {fmt(s['relative'])} |" in md
    assert np.isfinite(s["headroom"]) and s["headroom"] > 0


def test_budget_sensitivity_is_the_change_of_the_oracles_headline_p95():
    def iae(c, k, s):
        spec = _spec(k)
        return {"C1_agent_backend": spec, "ORACLE": 0.5 * spec, "ORACLE_x2": 0.495 * spec}[c]

    hr = headroom(_records(iae, ["C1_agent_backend", "ORACLE", "ORACLE_x2"]), B=50)
    rows = {r["submetric"]: r for r in hr["sensitivity"]}
    assert set(rows) == set(SUBS)
    for r in rows.values():
        assert r["variant"] == "ORACLE_x2" and r["cells"] == len(OPS) * len(ARMS)
        assert r["change"] == pytest.approx(-0.01)
    assert hr["backends"]["mpc:paper_agent"]["oracle"] == "ORACLE"
    assert {r["config"] for r in hr["beaten"]} == {"ORACLE_x2"}  # the default search is beaten
    # the variant is measured against the oracle, not checked as one; its beats are counted
    # in one row, not listed cell by cell
    assert set(hr["checked"]) == {"ORACLE"}
    n = len(OPS) * len(ARMS) * len(SUBS)
    assert hr["beaten_by_oracles"] == [
        {
            "oracle": "ORACLE",
            "config": "ORACLE_x2",
            "cells": n,
            "beaten": n,
            "max_by": pytest.approx(0.01),
        }
    ]
    md = "\n".join(headroom_section(hr))
    assert "### The search budget's sensitivity" in md
    assert f"| ORACLE | ORACLE_x2 | {n} | {n} | {fmt(1.0)} |" in md
    assert (
        "| ORACLE | ORACLE_x2 | F=" not in md and "No configuration but another oracle beat" in md
    )
    # a variant that is the 100 (no default-budget oracle in the sweep) is checked
    alone = headroom(_records(iae, ["C1_agent_backend", "ORACLE_x2"]), B=50)
    assert set(alone["checked"]) == {"ORACLE_x2"} and not alone["beaten"]


def test_a_cell_the_oracle_failed_or_never_ran_is_named():
    """A config finishing where the oracle failed is the plainest beat, yet was left out
    of ``beaten`` while counted as checked; a cell only one side ran vanished from the
    pairing instead of being listed unpaired."""
    ops = [(0.8, 0.45), (0.9, 0.475), (1.1, 0.525), (1.2, 0.55)]

    def rec(config, op, iae, status="done"):
        return {
            **{"config": config, "F": op[0], "zF": op[1], "scenario": "F_step_+20pct"},
            **{"submetric": "disturbance_rejection", "seed": 0, "status": status, "iae": iae},
            "condition": "exact",
        }

    recs = [rec("C1_agent_backend", op, 1.0) for op in ops] + [rec("RL", op, 0.5) for op in ops]
    recs += [rec("ORACLE", ops[0], math.inf, "failed"), rec("ORACLE", ops[1], 0.1)]
    h = headroom(recs, B=200)
    beaten = {(b["config"], b["cell"]) for b in h["beaten"]}
    assert ("RL", "F=0.8 zF=0.45 F_step_+20pct disturbance_rejection") in beaten
    assert all(b["by"] == math.inf for b in h["beaten"] if b["oracle_iae"] == math.inf)
    (b,) = h["backends"].values()
    why = {u["cell"]: u["why"] for u in b["unpaired"]}
    assert why["F=1.2 zF=0.55 F_step_+20pct disturbance_rejection"] == "the oracle did not run it"
    assert why["F=0.8 zF=0.45 F_step_+20pct disturbance_rejection"].startswith("the spec or")


def test_the_summary_sums_the_captures_denominator_and_a_partial_config_says_so():
    """A cell where the spec beats the oracle was summed in as negative headroom (2.2, not
    the captures' 2.7); a config that skipped a paired cell was ranked beside the others
    with nothing but its cell count to tell."""
    ops = [(0.8, 0.45), (0.9, 0.475), (1.1, 0.525), (1.2, 0.55)]

    def rec(config, op, iae):
        return {
            **{"config": config, "F": op[0], "zF": op[1], "scenario": "F_step_+20pct"},
            **{"submetric": "disturbance_rejection", "seed": 0, "status": "done", "iae": iae},
            "condition": "exact",
        }

    recs = [rec("C1_agent_backend", op, 1.0) for op in ops]
    recs += [rec("ORACLE", op, 1.5 if i == 0 else 0.1) for i, op in enumerate(ops)]
    recs += [rec("RL", op, 0.5) for op in (ops[0], *ops[2:])]  # skips a cell with headroom
    (b,) = headroom(recs, B=200)["backends"].values()
    summ = b["summary"]["disturbance_rejection"]
    assert summ["headroom"] == pytest.approx(2.7) and summ["with_headroom"] == 3
    row = b["configs"]["RL"]["disturbance_rejection"]
    assert row["missing"] == 1 and "1 paired cells not run" in row["note"]
