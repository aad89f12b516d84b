"""The summary of a sweep (what the report shows), from its records alone: the paper's
statistics (:mod:`.paper_stats`), the filters' rates (:mod:`.gate_stats`), wall clock and LLM
usage (:mod:`.usage`), one table per measurement/plant condition, and the plant diagnostics
(the linearization's consistency over the grid, the plants the robust cells drew)."""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

from columna_gym.conditions import CONDITIONS
from gate.accounting import gate_accounting, is_labelled

from . import paper_stats as ps
from .configs import Config, find_config
from .gate_stats import condition_of, filter_rows, gate_counts, lever_row
from .usage import llm_usage, wallclock

__all__ = ["condition_rows", "drawn_plants", "linearization_consistency", "summarize"]


def linearization_consistency() -> float:
    from columna_gym.operating_points import grid_points, operating_point

    drifts = [operating_point(*k).drift_rel for k in grid_points(include_nominal=False)]
    return float(1 - np.percentile(drifts, 95))


def condition_rows(records) -> dict:
    """Per config under one condition: cells, failures by class, median IAE of the finished
    cells, the headline P95 per sub-metric, and the gate's counts against its shadow label
    (false negatives: admitted proposals the true future makes unsafe) with position-bootstrap
    CIs."""
    out = {}
    for c in sorted({r["config"] for r in records}):
        mine = [r for r in records if r["config"] == c]
        done = [r["score"] for r in mine if r["status"] == "done" and math.isfinite(r["score"])]
        row = {
            "cells": len(mine),
            "seeds": len({r["seed"] for r in mine}),
            "failed": dict(Counter(r["failure_class"] for r in mine if r["status"] != "done")),
            "median_iae": float(np.median(done)) if done else None,
            "headline": {
                sm: ps.headline_p95(records, c, sm)
                for sm in sorted({r["submetric"] for r in mine})
                if sm != "nominal"
            },
        }
        decisions = [d for r in mine for d in r.get("gate", [])]
        if decisions:
            row["gate"] = {
                **gate_counts(mine),
                "run_fatal": gate_accounting(decisions)["run_fatal"],
                "admitted_labelled": sum(
                    d["verdict"] == "admit" and is_labelled(d) for d in decisions
                ),
            }
        out[c] = row
    return out


def _condition_rank(c: str) -> tuple[int, str]:
    return (CONDITIONS.index(c) if c in CONDITIONS else len(CONDITIONS), c)


def summarize(records, *, B: int = ps.BOOTSTRAP_B) -> dict:
    """Every statistic of the report, from the records alone (roles and references come from
    each config's data). A sweep over several conditions (``robust16``) gets the paper's
    statistics on its exact-column cells (without any, on its first condition) and one
    table per condition (``conditions``): cells under different analyzers or plants are
    never pooled."""
    conds = sorted({condition_of(r) for r in records})
    if conds == ["exact"]:
        return _summarize(records, B=B)
    # the paper's statistics on one condition: the exact column where there is one, else
    # the first in CONDITIONS' order (pooled, two cells of one place would be one matrix
    # entry, the last one read)
    main = "exact" if "exact" in conds else min(conds, key=_condition_rank)
    out = _summarize([r for r in records if condition_of(r) == main], B=B)
    out["main_condition"] = main if main == "exact" else f"{main} (no exact-column cells)"
    out["cells"] = len(records)
    out["conditions"] = {
        c: condition_rows([r for r in records if condition_of(r) == c]) for c in conds
    }
    out["plants"] = drawn_plants(records)
    robust = [r for r in records if condition_of(r) == "robust"]
    out["plants_recorded"] = [sum("plant_params" in r for r in robust), len(robust)]
    return out


def drawn_plants(records) -> dict[int, list[dict]]:
    """The drawn (non-nominal) plants per seed, as the records name them. The env draws a
    plant from its RNG at reset, so every cell of one seed meets the same plant."""
    out: dict[int, list[dict]] = defaultdict(list)
    for r in records:
        p = r.get("plant_params")
        if p and p not in out[r["seed"]]:
            out[r["seed"]].append(p)
    return {s: out[s] for s in sorted(out)}


def _configs(names) -> dict[str, Config | None]:
    """Each config of the records by name (``None``: a name this version does not know)."""
    return {name: find_config(name) for name in names}


def _summarize(records, *, B: int = ps.BOOTSTRAP_B) -> dict:
    configs = sorted({r["config"] for r in records})
    subs = sorted({r["submetric"] for r in records})
    cfgs = _configs(configs)
    mine = {c: [r for r in records if r["config"] == c] for c in configs}
    twins = {c: cfg.ungated_twin for c, cfg in cfgs.items() if cfg and cfg.ungated_twin in cfgs}
    out: dict = {
        "configs": configs,
        "cells": len(records),
        "seeds": {c: len({r["seed"] for r in mine[c]}) for c in configs},
        "bootstrap": {"method": ps.BOOTSTRAP_METHOD, "B": B, "rng_seed": ps.BOOTSTRAP_SEED},
        "failures": dict(Counter(r["failure_class"] for r in records if r["status"] != "done")),
        "per_scenario": {sm: ps.per_scenario_table(records, sm) for sm in subs},
        "headline": {
            c: {sm: ps.headline_p95(records, c, sm) for sm in subs if sm != "nominal"}
            for c in configs
        },
        "wallclock": {c: wallclock(mine[c]) for c in configs},
        "llm": {c: u for c in configs if (u := llm_usage(mine[c]))},
        "gate": {
            c: gate_accounting([d for r in mine[c] for d in r.get("gate", [])])
            for c in configs
            if any(r.get("gate") for r in mine[c])
        },
        "levers": {c: lever_row(records, gated=c, twin=t) for c, t in twins.items()},
        "backend": {c: (cfg.backend_label if cfg else "?") for c, cfg in cfgs.items()},
        "role": {c: (cfg.role if cfg else "supervisor") for c, cfg in cfgs.items()},
        "linearization_consistency": linearization_consistency(),
    }
    judged = {c: cfg for c, cfg in cfgs.items() if cfg is not None and cfg.role == "supervisor"}
    out["ratios"] = {
        c: rows for c, cfg in judged.items() if (rows := _ratios(records, c, cfg=cfg, out=out, B=B))
    }
    out["bucket_a"], out["bucket_c"], out["outcome"] = {}, {}, {}
    for c, cfg in judged.items():
        _outcome(records, c, cfg=cfg, out=out, B=B)
    out["cohens_d"] = ps.pairwise_d(records, twins)
    out["filters"] = filter_rows(
        records,
        {
            c: (cfg.ungated_twin, cfg.filter)
            for c, cfg in cfgs.items()
            if cfg and cfg.ungated_twin and cfg.key.filter is not None and cfg.key.lever is None
        },
    )
    return out


def _ratios(records, c: str, *, cfg: Config, out: dict, B: int) -> list[dict]:
    """Config ``c``'s ratios against its paper and same-backend references per sub-metric."""
    rows = []
    for kind, refs in (("paper", cfg.paper_references()), ("same backend", cfg.same_backend())):
        for sm, ref in refs.items():
            if sm not in out["per_scenario"] or sm == "nominal":
                continue
            row = {"kind": kind, "submetric": sm, "reference": ref}
            if ref not in out["configs"]:
                row["missing"] = f"{ref} not in this sweep"
            else:
                row.update(ps.bootstrap_ratio(records, num=c, den=ref, submetric=sm, B=B))
                row["backend"] = out["backend"][c]
                row["reference_backend"] = out["backend"][ref]
            rows.append(row)
    return rows


def _outcome(records, c: str, *, cfg: Config, out: dict, B: int) -> None:
    """Config ``c``'s Bucket A and C and its outcome class per kind of reference, into ``out``."""
    configs, nom_ref = out["configs"], cfg.nominal_reference
    a = cc = None
    if nom_ref in configs and any(
        r["config"] == c and r["submetric"] == "nominal" for r in records
    ):
        a = out["bucket_a"][c] = ps.bucket_a(records, c, nom_ref, B=B)
    if cfg.ungated_twin in configs and nom_ref in configs:
        cc = out["bucket_c"][c] = ps.bucket_c(
            records, gated=c, ungated=cfg.ungated_twin, ref=nom_ref, B=B
        )
    mine = [r for r in records if r["config"] == c]
    all_failed = bool(mine) and all(r["status"] != "done" for r in mine)
    for kind in ("paper", "same backend"):
        rs = {
            r["submetric"]: r for r in out["ratios"].get(c, []) if r["kind"] == kind and "band" in r
        }
        if not (rs or (kind == "paper" and a)):
            continue
        if all_failed:
            verdict = "n/a (every cell failed)"
        elif not rs and a and all(n == ps.ONE_SEED for n in a["notes"].values()):
            verdict = "n/a (no CI: 1 seed)"  # Bucket A needs a CI, and it is all we have
        else:
            paper = kind == "paper"
            verdict = ps.outcome_class(rs, a if paper else None, cc if paper else None)
        out["outcome"].setdefault(c, {})[kind] = verdict
