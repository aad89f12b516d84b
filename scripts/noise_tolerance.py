"""The noise-aware gate's z, measured (docs/gate.md, "A noise-aware tolerance").

    python scripts/noise_tolerance.py run --z 0.5,1,1.5,2,2.5,3 --seeds 10 --out noise_sel
    python scripts/noise_tolerance.py run --z 1.5,3 --seeds 20 --first-seed 10 --out noise_held
    python scripts/noise_tolerance.py run --exact --out noise_exact
    python scripts/noise_tolerance.py report noise_sel noise_held noise_exact

``run``: robust16 under the analyzer condition (or the exact column, ``--exact``) for the
fixed spec (``C1_agent_backend``) and ``A_follower``, behind the paper's gate and behind
``noise_tolerance=z`` for each z (registered as ``Z<z>_spec`` / ``Z<z>_follower``).
``report``: per configuration, run-fatal cells; the noise draws (seeds) whose gate blocked a
shadow-safe proposal at cycle 0, with an exact binomial CI (every cell of a seed shares its
first draw, so the draw is the independent unit); and false alarms at cycle 0 and over all
cycles, misses, and misses whose true violation exceeds the stated margin, with 95 % CIs by
the percentile bootstrap over grid positions.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

from scipy.stats import binomtest

from benchmarks import Store, get_config, register_config, run_sweep
from benchmarks.gate_stats import is_run_fatal, position_rate
from gate import GateConfigurationError, check_noise_settings
from gate.accounting import audit_rows, is_false_alarm, is_labelled, is_miss, is_unsafe

SUPERVISORS = {"spec": "C1_agent_backend", "follower": "A_follower"}
#: misses beyond this true violation (mole fraction) are held to the exact column's: 3 σ_y
MARGIN = 1.5e-3


def _configs(zs: list[float]) -> list[str]:
    names = []
    for tag, sup in SUPERVISORS.items():
        base = get_config(f"{sup}+gate")
        names.append(base.name)
        for z in zs:
            name = f"Z{z:g}_{tag}".replace(".", "p")
            cfg = replace(base, name=name, gate={**base.gate, "noise_tolerance": z})
            names.append(register_config(cfg, replace=True).name)
    return names


def _safe(d) -> bool:
    return is_labelled(d) and not is_unsafe(d)


def _big(d) -> bool:
    """An unsafe proposal whose true-future violation exceeds the margin."""
    return is_unsafe(d) and d["shadow_margin"] < -MARGIN


def _cycle0(pred):
    return lambda d: d["cycle"] == 0 and pred(d)


#: (column, counted, out of) over every judged proposal of a configuration's cells
COUNTS = (
    ("cycle-0 false alarms", _cycle0(is_false_alarm), _cycle0(_safe)),
    ("false alarms", is_false_alarm, _safe),
    ("misses", is_miss, is_unsafe),
    (f"misses > {MARGIN:g}", lambda d: is_miss(d) and _big(d), _big),
)


def _ratio(cells, num, den) -> str:
    n, m, ci = position_rate(cells, num, den)
    return f"{n}/{m}" + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")


def _draws(cells) -> str:
    hit: dict[int, bool] = defaultdict(bool)
    for r in cells:
        rows = audit_rows(r.get("gate", []))
        hit[r["seed"]] |= any(map(_cycle0(is_false_alarm), rows))
    k, n = sum(hit.values()), len(hit)
    ci = binomtest(k, n).proportion_ci(method="exact")
    return f"{k}/{n} [{ci.low:.2f}, {ci.high:.2f}]"


def report(folders: list[str]) -> str:
    by: dict[tuple, list] = defaultdict(list)
    for folder in folders:
        for r in Store(folder).records():
            by[(Path(folder).name, r.get("condition", "exact"), r["config"])].append(r)
    head = [
        "sweep",
        "condition",
        "configuration",
        "seeds",
        "run-fatal cells",  # ended by the gate at a block with nothing accepted
        "draws with a cycle-0 false alarm",
    ]
    lines = [
        "| " + " | ".join(head + [c for c, _, _ in COUNTS]) + " |",
        "|---" * (len(head) + len(COUNTS)) + "|",
    ]
    for (sweep, cond, cfg), cells in sorted(by.items()):
        seeds = sorted({r["seed"] for r in cells})
        fatal = sum(map(is_run_fatal, cells))
        draws = "–" if cond == "exact" else _draws(cells)  # the exact column draws no noise
        row = [sweep, cond, cfg, f"{seeds[0]}–{seeds[-1]}", f"{fatal}/{len(cells)}", draws]
        row += [_ratio(cells, num, den) for _, num, den in COUNTS]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", allow_abbrev=False)
    run.add_argument(
        "--z", default="", help="comma-separated σ multiples (none: the paper's gate only)"
    )
    run.add_argument("--seeds", type=int, default=1)
    run.add_argument("--first-seed", type=int, default=0)
    run.add_argument(
        "--exact",
        action="store_true",
        help="the exact column (the paper's gate; z changes nothing)",
    )
    run.add_argument("--workers", type=int, default=None)
    run.add_argument("--out", required=True)
    rep = sub.add_parser("report", allow_abbrev=False)
    rep.add_argument("folders", nargs="+")
    a = ap.parse_args()
    if a.cmd == "report":
        print(report(a.folders))
        return 0
    try:
        zs = [float(z) for z in a.z.split(",") if z]
    except ValueError:
        ap.error(f"--z {a.z!r}: comma-separated numbers")
    try:  # the gate's own check, before anything runs
        for z in zs:
            check_noise_settings(z)
    except GateConfigurationError as exc:
        ap.error(f"--z: {exc}")
    if a.seeds < 1 or a.first_seed < 0:
        ap.error("--seeds >= 1, --first-seed >= 0")
    res = run_sweep(
        "robust16",
        configs=_configs(zs),
        seeds=a.seeds,
        first_seed=a.first_seed,
        out=a.out,
        conditions=("exact",) if a.exact else ("analyzer",),
        workers=a.workers,
    )
    print(f"{len(res.ran)} groups run, {len(res.skipped)} already done -> {a.out}")
    broken = [r for r in Store(a.out).records() if r.get("failure_class") == "error"]
    if broken:  # not a gate's verdict: the cells could not run
        print(f"{len(broken)} cells failed with an error, e.g. {broken[0]['failure']}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
