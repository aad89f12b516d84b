"""``columna-bench report DIR``: Markdown + JSON of a sweep's statistics, and its figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

from .figures import all_figures
from .stats import summarize
from .store import Store, _clean

__all__ = ["write_report"]


def _fmt(v) -> str:
    if isinstance(v, float):
        return "∞" if math.isinf(v) else f"{v:.4g}"
    return str(v)


def write_report(root: str | Path) -> dict:
    store = Store(root)
    records = store.records()
    if not records:
        raise RuntimeError(f"{root} has no finished cells to report on")
    summary = summarize(records)
    out = Path(root) / "report"
    figs = all_figures(store, records, summary, out)
    summary["figures"] = [p.name for p in figs]
    (out / "report.json").write_text(json.dumps(_clean(summary), indent=1, default=str))
    lines = [
        f"# Sweep report: {store.manifest()['sweep']}",
        "",
        f"{summary['cells']} cells; failures: {summary['failures'] or 'none'}",
        "",
    ]
    for sm, table in summary["per_scenario"].items():
        arms = sorted({a for t in table.values() for a in t})
        lines += [
            f"## IAE per arm, {sm} (median over seeds; mole fraction·min; C0/C1 against "
            "the applied setpoints, as the paper's tables)",
            "",
            "| config | " + " | ".join(arms) + " | sum |",
            "|---" * (len(arms) + 2) + "|",
        ]
        for cfg, t in sorted(table.items()):
            vals = [t.get(a, {}).get("median", float("nan")) for a in arms]
            lines.append(
                f"| {cfg} | " + " | ".join(_fmt(v) for v in vals) + f" | {_fmt(sum(vals))} |"
            )
        lines.append("")
    if any(summary["headline"].values()):
        lines += [
            "## Headline: P95 over OPs of per-OP P95 over arms",
            "",
            "| config | sub-metric | P95 | finite OPs |",
            "|---|---|---|---|",
        ]
        for cfg, d in summary["headline"].items():
            for sm, h in d.items():
                lines.append(f"| {cfg} | {sm} | {_fmt(h['p95'])} | {h['ops_finite']}/{h['ops']} |")
        lines.append("")
    ratios = {c: d for c, d in summary.get("ratios", {}).items() if d}
    if ratios:
        lines += [
            "## Ratios to C1 (seed-level bootstrap 95 % CI, 10 000 resamples)",
            "",
            "| config | sub-metric | reference | ratio | CI | band |",
            "|---|---|---|---|---|---|",
        ]
        for cfg, d in ratios.items():
            for sm, r in d.items():
                ci = r["ratio_ci"] and f"[{_fmt(r['ratio_ci'][0])}, {_fmt(r['ratio_ci'][1])}]"
                lines.append(
                    f"| {cfg} | {sm} | {r['reference']} | {_fmt(r['ratio'])} | {ci} | {r['band']} |"
                )
        lines.append("")
    if summary.get("outcome"):
        lines += ["## Outcome class (from the bands)", ""]
        lines += [f"- **{c}**: {v}" for c, v in summary["outcome"].items()]
        lines.append("")
    if summary["gate"]:
        lines += ["## Gate accounting", ""]
        for cfg, g in summary["gate"].items():
            lines.append(f"- **{cfg}**: {g}")
        lines.append("")
    lines += [
        "## Supervisory-cycle wall clock (s)",
        "",
        "| config | P50 | P95 | P99 | max |",
        "|---|---|---|---|---|",
    ]
    for cfg, w in summary["wallclock"].items():
        if w:
            lines.append(
                f"| {cfg} | {_fmt(w['p50'])} | {_fmt(w['p95'])} | {_fmt(w['p99'])} "
                f"| {_fmt(w['max'])} |"
            )
    lines += [
        "",
        f"linearization_consistency = {summary['linearization_consistency']:.5f}",
        "",
        "## Figures",
        "",
    ] + [f"![{p.stem}]({p.name})" for p in figs]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    try:
        store.to_parquet(out / "cells.parquet")
    except ImportError:
        pass
    return summary
