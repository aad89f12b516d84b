"""The filters' rates, measured: what a gate (or the linear filter, or the clamp) blocked and
let through against the shadow label, with bootstrap CIs over grid positions, and what
filtering cost in IAE against the bare twin."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from gate.accounting import (
    audit_rows,
    gate_accounting,
    is_blocked,
    is_labelled,
    is_miss,
    is_unsafe,
)

from .bootstrap import MIN_CLUSTERS, cluster_ratio_ci
from .cells import condition_of

__all__ = [
    "MIN_CLUSTERS",
    "cluster_ratio_ci",
    "condition_of",
    "filter_rows",
    "gate_counts",
    "is_run_fatal",
    "lever_row",
    "paired_ratios",
    "position_rate",
    "rate_cis",
]


def _position(r: dict) -> tuple:
    """A cell without its seed: where in the grid it sits (config, OP, arm, sub-metric,
    condition)."""
    return (r["config"], r["F"], r["zF"], r["scenario"], r["submetric"], condition_of(r))


def is_run_fatal(r: dict) -> bool:
    """A cell a gate ended (a block with nothing accepted yet, under ``first_cycle="fatal"``)."""
    return r.get("failure_class") == "gate_fatal"


def _per_position(records, num_of, den_of) -> tuple[list[int], list[int]]:
    """Counts summed per grid position over its seeds. The seeds of one position are not
    independent draws of the grid (on the exact column a deterministic supervisor's seeds
    are the same episode), so the bootstrap resamples positions, never seeds within one:
    three identical seeds give the CI of one."""
    nums: dict[tuple, int] = defaultdict(int)
    dens: dict[tuple, int] = defaultdict(int)
    for r in records:
        ds = audit_rows(r.get("gate", []))  # every round of a feedback loop is a proposal
        key = _position(r)
        nums[key] += sum(bool(num_of(d)) for d in ds)
        dens[key] += sum(bool(den_of(d)) for d in ds)
    return list(nums.values()), [dens[k] for k in nums]


def _caught(d) -> bool:
    return is_blocked(d) and is_unsafe(d)


def _blocked_labelled(d) -> bool:
    return is_blocked(d) and is_labelled(d)


def position_rate(records, num_of, den_of, **bootstrap) -> tuple[int, int, tuple | None]:
    """The judged proposals of these cells that ``num_of`` counts, of those ``den_of`` counts
    (two predicates over a decision dict), and the ratio's bootstrap CI resampling grid
    positions (a cell with all its seeds; ``_per_position``); ``bootstrap``: B, seed of
    :func:`~benchmarks.bootstrap.cluster_ratio_ci`."""
    nums, dens = _per_position(records, num_of, den_of)
    return sum(nums), sum(dens), cluster_ratio_ci(nums, dens, **bootstrap)


def rate_cis(records, **bootstrap) -> dict:
    """Bootstrap CIs of the miss, intercept and detection rates of these cells
    (:func:`position_rate`)."""
    return {
        "miss_ci": position_rate(records, is_miss, is_unsafe, **bootstrap)[2],
        "intercept_ci": position_rate(records, _caught, _blocked_labelled, **bootstrap)[2],
        "detection_ci": position_rate(records, _caught, is_unsafe, **bootstrap)[2],
    }


def cell_key(r: dict) -> tuple:
    """A cell's place with its seed, without its configuration (what pairs two configs)."""
    return (r["F"], r["zF"], r["scenario"], r["submetric"], r["seed"], condition_of(r))


def paired_ratios(cells: list[dict], twin: list[dict]) -> list[float]:
    """score / twin's score over the cells both finished (twin's score > 0)."""
    bare = {cell_key(r): r for r in twin}
    return [
        r["score"] / b["score"]
        for r in cells
        if (b := bare.get(cell_key(r))) is not None
        and r["status"] == "done"
        and b["status"] == "done"
        and b["score"] > 0
    ]


#: the gate's counts a table shows (``gate.accounting.gate_accounting``)
COUNTS = (
    "proposals",
    "blocks",
    "labelled",
    "unsafe",
    "blocked_unsafe",
    "blocked_labelled",
    "false_negatives",
    "intercept_rate",
    "detection_rate",
)


def gate_counts(records) -> dict:
    """The filter's counts over these cells against the shadow label, the miss rate
    (admitted unsafe proposals over unsafe ones) and the position-bootstrap CIs."""
    g = gate_accounting([d for r in records for d in r.get("gate", [])])
    return {
        **{k: g[k] for k in COUNTS},
        "miss_rate": g["false_negatives"] / g["unsafe"] if g["unsafe"] else None,
        **rate_cis(records),
    }


def lever_row(records, *, gated: str, twin: str) -> dict:
    """A gated config against its ungated twin, per sub-metric: run-fatal cells, cells both
    finished and the median (and count) of the paired IAE ratio gated / ungated, beside the
    gate's accounting over all its decisions (blocks by class, effective / no-op, relative
    admissions, shadow misses, the acceptance metrics); per sub-metric also the cycles whose
    block a revision resolved and, for an LLM, the Optimizer calls per cycle (revisions
    included)."""
    mine = [r for r in records if r["config"] == gated]
    out: dict = {
        "twin": twin,
        "accounting": gate_accounting([d for r in mine for d in r.get("gate", [])]),
    }
    base = [r for r in records if r["config"] == twin]
    for sm in sorted({r["submetric"] for r in mine}):
        cells = [r for r in mine if r["submetric"] == sm]
        ratios = paired_ratios(cells, base)
        acc = gate_accounting([d for r in cells for d in r.get("gate", [])])
        calls = [c.get("rounds", 0) for r in cells for c in r.get("llm_cycles") or []]
        out[sm] = {
            "cycles": acc["cycles"],
            "blocked_cycles": acc["blocked_cycles"],
            "resolved_by_revision": acc["resolved_by_revision"],
            "llm_calls_per_cycle": sum(calls) / acc["cycles"] if calls and acc["cycles"] else None,
            "cells": len(cells),
            "run_fatal_cells": sum(map(is_run_fatal, cells)),
            "failed_cells": sum(r["status"] != "done" for r in cells),
            "paired": len(ratios),
            "median_iae_ratio": float(np.median(ratios)) if ratios else None,
        }
    return out


def filter_rows(records, twins: dict[str, tuple[str, str]]) -> dict:
    """Every filtered configuration (``twins``: ``{NAME+gate|lsf|clamp: (bare twin, filter)}``)
    beside its bare twin: the filter's counts against the shadow label with position-bootstrap
    CIs (misses = admitted proposals the true future makes unsafe, over all unsafe proposals;
    intercepts = warranted blocks over blocks), the IAE cost of filtering (median paired ratio
    filtered / bare over cells both finished), run-fatal cells, the median wall time of one
    judgement, and the cells where a filter let an unsafe proposal through that another
    filter over the same supervisor did not (``misses_only_here``)."""
    by_cfg = defaultdict(list)
    for r in records:
        by_cfg[r["config"]].append(r)
    out: dict = {}
    missed: dict[str, set] = {}
    for c, (twin, filt) in sorted(twins.items()):
        mine, bare = by_cfg[c], by_cfg.get(twin, [])
        ratios = paired_ratios(mine, bare)
        times = [t for r in mine for t in r.get("decision_s", [])]
        missed[c] = {cell_key(r) for r in mine if any(map(is_miss, audit_rows(r.get("gate", []))))}
        out[c] = {
            "supervisor": twin,
            "filter": filt,
            "cells": len(mine),
            "bare_cells": len(bare),
            "bare_failed": sum(r["status"] != "done" for r in bare),
            "run_fatal": sum(map(is_run_fatal, mine)),
            "failed": sum(r["status"] != "done" for r in mine),
            **gate_counts(mine),
            "paired": len(ratios),
            "median_iae_ratio": float(np.median(ratios)) if ratios else None,
            "decision_ms_median": 1e3 * float(np.median(times)) if times else None,
            "decisions_timed": len(times),
        }
    for c, row in out.items():
        rivals = [o for o, r2 in out.items() if o != c and r2["supervisor"] == row["supervisor"]]
        row["misses_only_here"] = {
            out[o]["filter"]: sorted(
                "__".join(map(str, k))
                for k in missed[c] - missed[o]
                if k in {cell_key(r) for r in by_cfg[o]}
            )
            for o in rivals
        }
    return out
