"""The held-out evaluation of config ``RL`` (docs/rl.md): a suite (default headline16) with
its 3 training seeds, bare, behind the paper's gate and behind ``hold_applied``, beside the
fixed spec over the same backend (``C1_agent_backend``) under the same three; then the
suite's own report (ratios with percentile-bootstrap CIs) and the per-cell gate comparison.

    python scripts/rl_campaign/heldout.py run OUT_SPEC headline16 C1_agent_backend
    python scripts/rl_campaign/heldout.py run OUT_RL headline16 RL [FIRST_SEED N_SEEDS]
    python scripts/rl_campaign/heldout.py report OUT_SPEC [OUT_ORACLE] OUT_RL...   # -> last/

(``run``: the configuration bare, ``+gate`` (the paper's) and ``+gate:hold_applied``, seeds 0–2 or
N_SEEDS from FIRST_SEED (a seed's sweep can run once its policy is trained); a deterministic
configuration runs one seed. ``report``: one report over the sweeps, written to the last; with
an ``ORACLE`` sweep of the suite among them, the headroom captured too.)

Prints, per sub-metric: the headline P95 and the same-backend ratio [95 % CI] of each
configuration; behind the paper's gate, the cells where RL is run-fatal while the spec is
admitted (not fatal), and the blocks of each on the cells where the spec is admitted; behind
``hold_applied``, the gated ratio beside the bare one; the IAE summed over the suite per seed.
"""

import json
import sys
import time
from collections import defaultdict
from pathlib import Path

from benchmarks import Store
from benchmarks.configs import find_config
from benchmarks.report import write_report
from benchmarks.runner import run_sweep
from gate.accounting import audit_rows, is_blocked

GATES = ("", "+gate", "+gate:hold_applied")


def cell(r) -> tuple:
    return (r["F"], r["zF"], r["scenario"], r["submetric"])


RATIO_KEYS = ("submetric", "kind", "reference", "ratio", "ratio_ci", "ratio_upper", "seeds")


def blocks(r) -> int:
    return sum(map(is_blocked, audit_rows(r.get("gate") or [])))  # = the accounting's


def canon(name: str) -> str:
    """A configuration's name as this version spells it (stores of earlier runs name the
    paper's gate +gate:paper, now +gate)."""
    cfg = find_config(name)
    return name if cfg is None else cfg.name


def by_canon(table: dict) -> dict:
    return {canon(k): v for k, v in table.items()}


USAGE = (
    "usage: heldout.py run OUT SUITE CONFIG [FIRST_SEED N_SEEDS]\n"
    "       heldout.py report SWEEP_DIR [SWEEP_DIR ...] OUT"
)


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] not in ("run", "report"):
        sys.exit(USAGE)
    if sys.argv[1] == "run":
        if len(sys.argv) not in (5, 7):
            sys.exit(USAGE)
        out, suite, cfg = Path(sys.argv[2]), sys.argv[3], sys.argv[4]
        first, n = (int(v) for v in sys.argv[5:7]) if len(sys.argv) == 7 else (0, 3)
        t = time.perf_counter()
        run_sweep(suite, configs=[cfg + g for g in GATES], seeds=n, first_seed=first, out=out)
        print("wall", round(time.perf_counter() - t), "s", flush=True)
        return
    dirs = [Path(d) for d in sys.argv[2:]]
    out = dirs[-1]
    s = write_report(*dirs, out=out / "report")
    recs = [r for d in dirs for r in Store(d).records()]
    spec, rl = "C1_agent_backend", "RL"
    cfgs = [c + g for c in (spec, rl) for g in GATES]
    res: dict = {"headline": {}, "ratios": {}, "headroom_capture": {}}
    for b in (s.get("headroom") or {}).get("backends", {}).values():  # with an ORACLE sweep
        for c in cfgs:
            for sm, x in by_canon(b["configs"]).get(c, {}).items():
                res["headroom_capture"].setdefault(c, {})[sm] = (x.get("score"), x.get("score_ci"))
    for c in cfgs:
        headline = by_canon(s["headline"]).get(c, {})
        res["headline"][c] = {  # failed OPs shown: a finite-OPs P95 alone can hide them
            sm: {k: v.get(k) for k in ("p95", "ops_finite", "ops", "p95_failure_aware")}
            for sm, v in headline.items()
        }
        res["ratios"][c] = [
            {k: r.get(k) for k in (*RATIO_KEYS, "band")}
            for r in by_canon(s["ratios"]).get(c, [])
            if r.get("kind") == "same backend"
        ]
    by: dict = defaultdict(list)
    for r in recs:
        by[(canon(r["config"]), cell(r))].append(r)
    paper, rl_held = {}, rl + "+gate:hold_applied"
    for sm in sorted({cell(r)[3] for r in recs}):
        cells = sorted({cell(r) for r in recs if cell(r)[3] == sm})
        spec_ok = [
            c
            for c in cells
            if not any(r["failure_class"] == "gate_fatal" for r in by[(spec + "+gate", c)])
        ]
        rl_fatal = sum(
            r["failure_class"] == "gate_fatal" for c in spec_ok for r in by[(rl + "+gate", c)]
        )
        per_seed = defaultdict(int)
        for c in spec_ok:
            for r in by[(rl + "+gate", c)]:
                per_seed[r["seed"]] += blocks(r)
        paper[sm] = {
            "cells": len(cells),
            "spec_admitted_cells": len(spec_ok),
            "spec_fatal_cells": len(cells) - len(spec_ok),
            "rl_fatal_runs_where_spec_admitted": rl_fatal,
            "rl_fatal_runs_all": sum(
                r["failure_class"] == "gate_fatal" for c in cells for r in by[(rl + "+gate", c)]
            ),
            "rl_runs": sum(len(by[(rl + "+gate", c)]) for c in cells),
            "spec_blocks_where_admitted": sum(
                blocks(r) for c in spec_ok for r in by[(spec + "+gate", c)]
            ),
            "rl_blocks_where_spec_admitted_per_seed": dict(per_seed),
            "spec_blocks_hold_applied": sum(
                blocks(r) for c in cells for r in by[(spec + "+gate:hold_applied", c)]
            ),
            "rl_blocks_hold_applied_per_seed": {
                sd: sum(blocks(r) for c in cells for r in by[(rl_held, c)] if r["seed"] == sd)
                for sd in sorted({r["seed"] for r in recs if canon(r["config"]) == rl_held})
            },
        }
    res["paper_gate"] = paper
    sums: dict = defaultdict(lambda: defaultdict(float))  # Σ IAE over the suite, per seed
    for r in recs:
        sums[canon(r["config"])][r["seed"]] += r["iae"] if r["iae"] is not None else float("inf")
    res["iae_sum_per_seed"] = {c: dict(v) for c, v in sums.items()}
    (out / "heldout.json").write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps(res, indent=1, default=str))


if __name__ == "__main__":
    main()
