"""``columna-bench report DIR``: Markdown + JSON of a sweep's statistics, and its figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

from .figures import all_figures
from .stats import summarize
from .store import Store, json_safe

__all__ = ["write_report"]


#: Table columns: the five arms, the setpoint arm merged (tracked for C0/C1, hold for agents).
ARM_COLUMNS = {
    ("F_step_+20pct",): "F +20 %",
    ("F_step_-20pct",): "F −20 %",
    ("zF_step_+10pct",): "zF +10 %",
    ("zF_step_-10pct",): "zF −10 %",
    ("yD_track_+0p5pct", "yD_setpoint_+0p5pct"): "yD arm (tracked / hold)",
}


def _fmt(v) -> str:
    if isinstance(v, float):
        return "∞" if math.isinf(v) else f"{v:.4g}"
    return str(v)


def _llm_section(usage: dict) -> list[str]:
    """Tokens, pace, retries and cost per LLM config (and model)."""
    if not usage:
        return []

    def p(d, k):
        return _fmt(d[k]) if d else "–"

    lines = [
        "",
        "## LLM usage per config and model",
        "",
        "LLM s per cycle against the 5-min (300 s) process period; cost only where the "
        "endpoint file gives prices.",
        "",
        "| config | endpoint / model | cycles | tokens/cycle P50 / P95 | LLM s/cycle P50 / P95 / "
        "max | requests | retries (s waited) | cost per cell | cost total |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    total, priced = 0.0, False
    for cfg, u in usage.items():
        t, lat = u["tokens_per_cycle"], u["llm_s_per_cycle"]
        cost = u["cost_usd_total"]
        if cost is not None:
            total, priced = total + cost, True
        per_cell = "–" if u["cost_usd_per_cell"] is None else f"${u['cost_usd_per_cell']:.4f}"
        tot = "–" if cost is None else f"${cost:.4f}"
        lines.append(
            f"| {cfg} | {', '.join(u['endpoint'])} / {', '.join(u['models'])} | {u['cycles']} "
            f"| {p(t, 'p50')} / {p(t, 'p95')} | {p(lat, 'p50')} / {p(lat, 'p95')} / "
            f"{p(lat, 'max')} | {u['requests']} | {u['retries']} ({u['retry_wait_s']:.1f}) "
            f"| {per_cell} | {tot} |"
        )
    lines.append("")
    lines.append(f"Sweep cost: {f'${total:.4f}' if priced else 'no prices given'}.")
    return lines


def write_report(root: str | Path) -> dict:
    store = Store(root)
    records = store.records()
    if not records:
        raise RuntimeError(f"{root} has no finished cells to report on")
    summary = summarize(records)
    out = Path(root) / "report"
    figs = all_figures(store, records, summary, out)
    summary["figures"] = [p.name for p in figs]
    (out / "report.json").write_text(json.dumps(json_safe(summary), indent=1, default=str))
    lines = [
        f"# Sweep report: {store.manifest()['sweep']}",
        "",
        f"{summary['cells']} cells; failures: {summary['failures'] or 'none'}",
        "",
    ]
    for sm, table in summary["per_scenario"].items():
        lines += [
            f"## IAE per arm, {sm} (median over seeds; mole fraction·min; C0/C1 against "
            "the applied setpoints, as the paper's tables)",
            "",
            "| config | " + " | ".join(ARM_COLUMNS.values()) + " | sum |",
            "|---" * (len(ARM_COLUMNS) + 2) + "|",
        ]
        for cfg, t in sorted(table.items()):
            vals = [
                next((t[a]["median"] for a in arms if a in t), float("nan")) for arms in ARM_COLUMNS
            ]
            lines.append(
                f"| {cfg} | " + " | ".join(_fmt(v) for v in vals) + f" | {_fmt(sum(vals))} |"
            )
        lines += [
            "",
            "The fifth arm is the tracked y_D step (0.99 → 0.995) for the baseline "
            "configurations and the paper's undisturbed hold for the agent ones.",
            "",
        ]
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
    lines += _llm_section(summary.get("llm", {}))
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
