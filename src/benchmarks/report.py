"""``columna-bench report DIR``: the sweep's statistics as a document (Markdown + JSON, the
same numbers in both) and its figures. One function per section."""

from __future__ import annotations

import json
import math
from pathlib import Path

from .cells import condition_of
from .figures import all_figures
from .headroom import headroom
from .paper_stats import ARM_GROUPS, group_value
from .stats import summarize
from .store import Store, SweepSet, SweepSetError, json_safe, records_to_parquet

__all__ = ["ARM_COLUMNS", "fmt", "headroom_section", "write_report"]


#: Table columns: the five arms, the setpoint arm merged (tracked for C0/C1, hold for agents).
ARM_COLUMNS = ARM_GROUPS

#: what each figure shows, printed under it
CAPTIONS = {
    "per_scenario_iae": "Nominal point: median IAE per arm and configuration (log scale), and "
    "each configuration's supervisory-cycle wall clock P95.",
    "regime_map": "Per-OP P95 over arms of the seed-mean IAE (the headline's per-OP figure) "
    "on the F × zF grid, one panel per configuration (rows) and sub-metric (columns); ∞ where "
    "an arm failed.",
    "peak_deviation": "Worst distance from the operator's target at step ends, per "
    "configuration and arm (completed cells).",
    "gate_timeline": "The gate's verdict on every proposal over time (first 40 gated cells).",
    "dashboard": "Process (y_D, x_B) against control (LT, VB), nominal point, F −20 %.",
    "tray_heatmap": "Change of every tray's composition over the episode, nominal point, F −20 %.",
    "pareto_front": "C1's move-penalty sweep: nominal aggregate against the worst corner.",
}


def fmt(v) -> str:
    """One number as every table prints it (report.md and the tests use this)."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return "∞" if math.isinf(v) else f"{v:.4g}"
    return str(v)


def _table(header: str, rows: list[list]) -> list[str]:
    """A Markdown table; ``header`` names the columns, `` | ``-separated."""
    return [
        f"| {header} |",
        "|" + "---|" * len(header.split(" | ")),
        *(
            "| " + " | ".join(fmt(c) if not isinstance(c, str) else c for c in r) + " |"
            for r in rows
        ),
        "",
    ]


def _wall_time(runs: list[dict]) -> str:
    """The logged runs' wall time; runs stopped by a signal are counted and named. A run
    killed outright (SIGKILL, power loss) logs nothing: say so rather than guess."""
    if not runs:
        return "not logged (no run ended, or each was killed outright)"
    wall = sum(r.get("wall_s", 0.0) for r in runs)
    stopped = [r["interrupted"] for r in runs if r.get("interrupted")]
    text = f"{wall:.1f} s over {len(runs)} logged run(s)"
    if stopped:
        text += f", {len(stopped)} interrupted ({', '.join(sorted(set(stopped)))})"
    return text + "; runs killed outright are not logged"


def _directory_rows(man: dict) -> list[list[str]]:
    """Rows naming each directory of a report over several sweeps (none for one)."""
    dirs = man.get("directories") or []
    if len(dirs) < 2:
        return []
    rows = [
        [
            "sweep directories",
            "; ".join(
                f"{d['path']} ({', '.join(d['configs'])}; git {str(d['git_revision'])[:12]})"
                for d in dirs
            ),
        ]
    ]
    if not man.get("versions"):
        rows.append(
            [
                "package versions differ",
                "; ".join(
                    f"{d['path']}: " + ", ".join(f"{k} {v}" for k, v in d["versions"].items())
                    for d in dirs
                ),
            ]
        )
    return rows


def _run_section(store: Store | SweepSet, records: list[dict], summary: dict) -> list[str]:
    man = store.manifest()
    sweep = man.get("sweep", {})
    models = sorted(
        {
            f"{(r.get('model') or {}).get('model')} at {(r.get('model') or {}).get('base_url')} "
            f"(family {(r.get('model') or {}).get('family')}, T = "
            f"{(r.get('model') or {}).get('temperature')})"
            for r in records
            if r.get("model")
        }
    )
    prompts = sorted(
        {
            (r["llm_cycles"][0]["prompt"], r["prompt_sha256"][:12])
            for r in records
            if r.get("prompt_sha256") and r.get("llm_cycles")
        }
    )
    versions = man.get("versions", {})
    runs = store.runs()
    fails = summary["failures"]
    rows = [
        ["suite", str(sweep.get("suite"))],
        ["configurations", ", ".join(summary["configs"])],
        ["seeds", ", ".join(f"{c}: {n}" for c, n in summary["seeds"].items())],
        [
            "cells",
            f"{summary['cells']} ("
            + (", ".join(f"{k}: {v}" for k, v in fails.items()) or "none failed")
            + ")",
        ],
        ["models and endpoints", "; ".join(models) or "none (no LLM configuration)"],
        ["prompts (SHA-256)", ", ".join(f"{p} {h}…" for p, h in prompts) or "–"],
        ["package versions", ", ".join(f"{k} {v}" for k, v in versions.items())],
        ["git revision", str(man.get("git_revision", "unknown"))],
        *_directory_rows(man),
        ["sweep wall time", _wall_time(runs)],
        [
            "bootstrap",
            f"{summary['bootstrap']['method']}, B = {summary['bootstrap']['B']}, RNG seed "
            f"{summary['bootstrap']['rng_seed']}; no CI with fewer than 2 seeds",
        ],
    ]
    return ["## Run", "", *_table(" | ", rows)]


def _per_arm_section(summary: dict) -> list[str]:
    lines = []
    for sm, table in summary["per_scenario"].items():
        lines += [
            f"## IAE per arm, {sm.replace('_', ' ')}",
            "",
            "Median over seeds (mole fraction·min) of the finished cells"
            + ("" if sm == "nominal" else ", pooled over the OPs")
            + "; a configuration that fails its hardest cells drops them from its median, "
            "so read it beside its failed cells (and the headline's failure-aware P95). "
            "C0/C1 against the applied setpoints, as the paper's tables. The fifth arm is the "
            "tracked y_D step (0.99 → 0.995) for the baseline configurations and the paper's "
            "undisturbed hold for the agent ones.",
            "",
        ]
        rows = []
        for cfg, t in sorted(table.items()):
            medians = {a: v["median"] for a, v in t.items()}
            vals = [group_value(medians, arms) for arms in ARM_COLUMNS]
            failed = sum(t[a]["failed"] for a in t)
            rows.append([cfg, *vals, sum(vals), f"{failed}/{sum(t[a]['n'] for a in t)}"])
        lines += _table(" | ".join(["config", *ARM_COLUMNS.values(), "sum", "failed cells"]), rows)
    return lines


def _headline_section(summary: dict) -> list[str]:
    rows = []
    for cfg, d in summary["headline"].items():
        for sm, h in d.items():
            finite = f"{h['ops_finite']}/{h['ops']}"
            sub = sm.replace("_", " ")
            rows.append(
                [cfg, summary["backend"][cfg], sub, h["p95"], finite, h["p95_failure_aware"]]
            )
    if not rows:
        return []
    return [
        "## Headline: P95 over OPs of the per-OP P95 over arms",
        "",
        "The reference analyzer's figure leaves out the OPs where an arm failed (finite OPs "
        "k/n); the failure-aware one counts a failed cell as +∞, so failing at the hardest OPs "
        "can never lower a score.",
        "",
        *_table(
            "config | backend | sub-metric | P95 (finite OPs) | finite OPs | P95, failed = ∞",
            rows,
        ),
    ]


def _ci(r: dict) -> str:
    if r.get("ratio_ci") is None:
        return r.get("ci_note") or "–"
    ci = f"[{fmt(r['ratio_ci'][0])}, {fmt(r['ratio_ci'][1])}]"
    return f"{ci} ({r['ci_note']})" if r.get("ci_note") else ci


def _ratio_section(summary: dict) -> list[str]:
    rows = []
    for cfg, rs in summary["ratios"].items():
        for r in rs:
            sm = r["submetric"].replace("_", " ")
            if "missing" in r:
                rows.append([cfg, sm, r["kind"], r["reference"], "–", r["missing"], *["–"] * 4])
                continue
            rows.append(
                [
                    f"{cfg} ({r['backend']})",
                    sm,
                    r["kind"],
                    f"{r['reference']} ({r['reference_backend']})",
                    r["ratio"],
                    _ci(r),
                    "–" if r.get("ratio_upper") is None else r["ratio_upper"],
                    r["band"],
                    f"{r['num_ops_finite']}/{r['ops']} vs {r['den_ops_finite']}/{r['den_ops']}",
                    f"{r['seeds']}{' paired' if r['paired'] else ''}",
                ]
            )
    if not rows:
        return []
    b = summary["bootstrap"]
    return [
        "## Ratios to the references",
        "",
        "Headline P95 (finite OPs) of the configuration over its reference's. *paper*: the "
        "paper's C1 (×1 for target acquisition, ×100 for disturbance rejection), a "
        "per-OP-linearized MPC; *same backend*: the fixed spec over the configuration's own "
        f"backend. CI: {b['method']}, B = {b['B']}; none with one seed, and then the band is "
        "read off the point. The band is read off *upper*, the analyzer's statistic: the "
        "P95 over OPs of each OP's upper-CI P95 (its seeds resampled jointly over its arms) "
        "over the reference's point value.",
        "",
        *_table(
            "config (backend) | sub-metric | reference | reference config (backend) | "
            "ratio | 95 % CI | upper | band | finite OPs (config vs reference) | seeds",
            rows,
        ),
    ]


def _outcome_section(summary: dict) -> list[str]:
    if not summary["outcome"]:
        return []
    rows = [
        [c, d.get("paper", "–"), d.get("same backend", "–")] for c, d in summary["outcome"].items()
    ]
    return [
        "## Outcome class (supervisor configurations with a reference)",
        "",
        *_table("config | against the paper's C1 | against the same backend", rows),
    ]


def _by_class(by: dict) -> str:
    return f"{by['constraint']} / {by['integration_failure']} / {by['invalid_proposal']}"


def _rate(n: int, d: int, r) -> str:
    return f"{fmt(r)} ({n}/{d})" if r is not None else "no label"


def _gate_section(summary: dict) -> list[str]:
    if not summary["gate"]:
        return []
    rows = []
    for cfg, g in summary["gate"].items():
        rows.append(
            [
                cfg,
                g["proposals"],
                g["blocks"],
                _by_class(g["blocks_by_class"]),
                g["fast_fail"],
                g["effective"],
                g["no_op"],
                g["run_fatal"],
                g["labelled"],
                _rate(g["blocked_unsafe"], g["blocked_labelled"], g["intercept_rate"]),
                _rate(g["blocked_unsafe"], g["unsafe"], g["detection_rate"]),
                g["false_negatives"] if g["labelled"] else "no label",
                g["paper_intercept_rate"],
            ]
        )
    return [
        "## Gate accounting",
        "",
        "Rates against the shadow label (the proposal's 30-min fork under the true future "
        "feed); without it, no rate. The paper's intercept rate uses the gate's own fork as "
        "the label (its detection rate is 1 by construction) and decides nothing here.",
        "",
        *_table(
            "config | proposals | blocks | by class (constraint / integration / invalid) | "
            "fast-fail | effective | no-op | run-fatal | labelled | intercept | detection | "
            "false negatives | paper's intercept (by construction)",
            rows,
        ),
        *_acceptance_lines(summary["gate"]),
    ]


def _acceptance_lines(gates: dict) -> list[str]:
    """The acceptance metrics per configuration (``gate.accounting``: every round of the
    feedback lever is a proposal)."""
    rows = []
    for cfg, g in gates.items():
        if "cycles" not in g:
            continue
        stops = ", ".join(f"{k} {v}" for k, v in sorted(g["revision_stops"].items())) or "–"
        rows.append(
            [
                cfg,
                g["cycles"],
                g["proposals"],
                _rate(g["admitted"], g["proposals"], g["acceptance_rate"]),
                fmt(g["first_acceptance_rate"]),
                g["blocked_cycles"],
                fmt(g["rounds_per_block"]),
                g["resolved_by_revision"],
                g["resolved_by_substitute"],
                g["unresolved_fatal"],
                stops,
                g["revised_admitted"],
                (
                    "–"
                    if not g["revised_admitted"]
                    else g["revised_shadow_misses"]
                    if g["revised_labelled"]
                    else "no label"
                ),
            ]
        )
    if not rows:
        return []
    return [
        "",
        "Acceptance: every proposal judged, the revisions of the feedback lever included "
        "(acceptance = admitted / proposals); the first proposal of each cycle admitted; the "
        "cycles whose first proposal was blocked, the revision rounds per such cycle, and how "
        "each ended: admitted after a revision, the substitute executed (the last accepted "
        "setpoint, a filter's projection or the applied setpoints), or run-fatal; why a loop "
        "ended on a block; the admitted revisions and those the shadow label calls unsafe.",
        "",
        *_table(
            "config | cycles | proposals | acceptance | first-proposal acceptance | "
            "blocked cycles | revisions / blocked cycle | resolved by revision | "
            "by substitute | run-fatal | loop ended by | revisions admitted | "
            "revised shadow misses",
            rows,
        ),
    ]


def _lever_section(summary: dict) -> list[str]:
    levers = summary.get("levers") or {}
    if not levers:
        return []
    rows = []
    for cfg, row in levers.items():
        a = row["accounting"]
        for sm in (k for k in row if k not in ("twin", "accounting")):
            r = row[sm]
            rows.append(
                [
                    cfg,
                    row["twin"],
                    sm.replace("_", " "),
                    f"{r['run_fatal_cells']}/{r['cells']}",
                    _by_class(a["blocks_by_class"]),
                    f"{a['effective']} / {a['no_op']}",
                    a["relative_admits"],
                    a["false_negatives"] if a["labelled"] else "no label",
                    f"{fmt(r['median_iae_ratio'])} ({r['paired']})",
                    (
                        f"{r['resolved_by_revision']} / {r['blocked_cycles']}"
                        if "blocked_cycles" in r
                        else "–"
                    ),
                    fmt(r.get("llm_calls_per_cycle")),
                ]
            )
    return [
        "## Gate levers",
        "",
        "Each gated configuration against its ungated twin: run-fatal cells (a block at cycle 0 "
        "with nothing to substitute), blocks by class, effective vs no-op blocks, admissions by "
        "the relative rule, shadow misses (admitted proposals whose fork under the true future "
        "feed violates; counted only with the shadow lever on) and the median paired IAE ratio "
        "gated / ungated over the cells both finished (their count in brackets), the cycles "
        "of the sub-metric whose first proposal was blocked and a revision resolved (the "
        "feedback lever), and the Optimizer calls per cycle of an LLM (revisions included). "
        "Decision counts are over every sub-metric of the config.",
        "",
        *_table(
            "config | ungated twin | sub-metric | run-fatal cells | "
            "blocks (constraint / integration / invalid) | effective / no-op | "
            "relative admits | shadow misses | median IAE ratio (paired) | "
            "blocked cycles resolved by revision | LLM calls / cycle",
            rows,
        ),
    ]


def _ci_text(ci) -> str:
    return "" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]"


def _miss_cells(g: dict, *, unlabelled: str = "–") -> tuple[str, str]:
    """A filter's misses / unsafe and intercepts / blocks, each with its CI."""
    misses = f"{g['false_negatives']} / {g['unsafe']}{_ci_text(g['miss_ci'])}"
    caught = f"{g['blocked_unsafe']} / {g['blocked_labelled']}{_ci_text(g['intercept_ci'])}"
    return (misses if g["labelled"] else unlabelled, caught if g["blocked_labelled"] else "–")


def _filter_section(summary: dict) -> list[str]:
    rows_in = summary.get("filters") or {}
    if not rows_in:
        return []
    rows, only = [], []
    for r in rows_in.values():
        rows.append(
            [
                r["supervisor"],
                r["filter"],
                r["cells"],
                r["run_fatal"],
                f"{r['blocks']} / {r['proposals']}",
                *_miss_cells(r, unlabelled="no label"),
                "–"
                if not r["unsafe"]
                else f"{r['blocked_unsafe']} / {r['unsafe']}{_ci_text(r['detection_ci'])}",
                f"{fmt(r['median_iae_ratio'])} ({r['paired']})",
                "–" if r["decision_ms_median"] is None else f"{r['decision_ms_median']:.2f}",
            ]
        )
        for other, cells in r["misses_only_here"].items():
            if cells:
                shown = ", ".join(cells[:6]) + (
                    f" (+{len(cells) - 6} more)" if len(cells) > 6 else ""
                )
                only.append(
                    f"- {r['supervisor']}: **{r['filter']}** let an unsafe proposal through "
                    f"where **{other}** did not, in {len(cells)} cell(s): {shown}"
                )
    return [
        "## Filters",
        "",
        "Each supervisor bare and behind each filter, on the same cells. Misses: admitted "
        "proposals whose 30-min fork under the true future feed violates a constraint, over all "
        "such (unsafe) proposals; intercepts: warranted blocks over blocks; detection: caught "
        "over unsafe; 95 % CIs by a percentile bootstrap over grid positions (a cell with all "
        "its seeds: an episode's proposals are not independent, nor are the seeds of one "
        "position); no CI over fewer than 10 positions with a denominator. IAE cost: median "
        "paired IAE ratio filtered / bare over the cells both finished (count). Decision: "
        "median wall time of one judgement (single-env cells; a batched run times all rows at "
        "once and is not shown per row).",
        "",
        *_table(
            "supervisor | filter | cells | run-fatal | blocks / proposals | "
            "misses / unsafe | intercepts / blocks | detected / unsafe | "
            "IAE ratio (paired) | decision ms",
            rows,
        ),
        "",
        *(
            only
            or ["No cell where one filter missed what another over the same supervisor caught."]
        ),
        "",
    ]


def _condition_section(summary: dict) -> list[str]:
    conds = summary.get("conditions")
    if not conds:
        return []
    rows = []
    for cond, table in conds.items():
        for cfg, r in table.items():
            hl = r["headline"]
            g = r.get("gate")
            fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failed"].items())) or "0"
            rows.append(
                [
                    cond,
                    cfg,
                    r["cells"],
                    r["seeds"],
                    fails,
                    r["median_iae"],
                    *(
                        (hl[sm]["p95"] if sm in hl else "–")
                        for sm in ("target_acquisition", "disturbance_rejection")
                    ),
                    "–" if g is None else f"{g['blocks']} / {g['proposals']}",
                    "–" if g is None else g["run_fatal"],
                    *(("–", "–") if g is None else _miss_cells(g)),
                ]
            )
    return [
        "## Conditions",
        "",
        f"The tables above are on the {summary.get('main_condition', 'exact')} column's cells. "
        "Per condition (exact: the paper's column; analyzer: samples each minute, 2-min dead "
        "time, noise σ = (5e-4, 2e-4), PI loops on the samples; robust: the analyzers and a "
        "plant drawn per seed, the same for every cell of that seed): median IAE of the "
        "finished cells, headline P95 (finite OPs), and the gate's blocks, misses (admitted "
        "proposals whose true-future fork violates, over all such proposals) and intercepts "
        "(warranted blocks over blocks), 95 % CIs by a percentile bootstrap over grid "
        "positions (a cell with all its seeds; none over fewer than 10 with a denominator).",
        "",
        *_table(
            "condition | config | cells | seeds | failed | median IAE | P95 TA | P95 DR | "
            "blocks / proposals | run-fatal | misses / unsafe | intercepts / blocks",
            rows,
        ),
        *_plants_lines(summary.get("plants") or {}, summary.get("plants_recorded")),
    ]


def _plants_lines(plants: dict, recorded: list[int] | None) -> list[str]:
    """The drawn plants the robust cells met, one line per seed (when the records say)."""
    if not plants:
        return []
    with_plant, robust = recorded or (None, None)
    lines = [
        "",
        "Drawn plants (alpha, tau_L min, M0 kmol, qF), per seed; the robust CIs are over grid "
        "positions given these plants, not over plants"
        + (
            f" ({with_plant} of {robust} robust cells record their plant; older records do not):"
            if with_plant != robust
            else ":"
        ),
    ]
    for seed, ps in plants.items():
        named = "; ".join(", ".join(f"{k} {fmt(v)}" for k, v in p.items()) for p in ps)
        lines.append(f"- seed {seed}: {named}")
    return [*lines, ""]


def _wallclock_section(summary: dict) -> list[str]:
    rows = [
        [c, w["p50"], w["p95"], w["p99"], w["max"]] for c, w in summary["wallclock"].items() if w
    ]
    return [
        "## Supervisory-cycle wall clock (s)",
        "",
        *_table("config | P50 | P95 | P99 | max", rows),
    ]


def _llm_section(usage: dict) -> list[str]:
    """Tokens, pace, retries and cost per LLM config (and model)."""
    if not usage:
        return []

    def p(d, k):
        return fmt(d[k]) if d else "–"

    rows, total, priced = [], 0.0, False
    for cfg, u in usage.items():
        t, lat = u["tokens_per_cycle"], u["llm_s_per_cycle"]
        cost = u["cost_usd_total"]
        if cost is not None:
            total, priced = total + cost, True
        rows.append(
            [
                cfg,
                f"{', '.join(u['endpoint'])} / {', '.join(u['models'])}",
                f"{u['cycles']} ({u['escalated_cycles']})",
                f"{p(t, 'p50')} / {p(t, 'p95')}",
                f"{p(lat, 'p50')} / {p(lat, 'p95')} / {p(lat, 'max')}",
                u["requests"],
                f"{u['retries']} ({u['retry_wait_s']:.1f})",
                "–" if u["cost_usd_per_cell"] is None else f"${u['cost_usd_per_cell']:.4f}",
                "–" if cost is None else f"${cost:.4f}",
            ]
        )
    return [
        "## LLM usage per config and model",
        "",
        "LLM s per cycle against the 5-min (300 s) process period; cost only where the "
        "endpoint file gives prices.",
        "",
        *_table(
            "config | endpoint / model | cycles (escalated) | tokens/cycle P50 / P95 | "
            "LLM s/cycle P50 / P95 / max | requests | retries (s waited) | cost per cell | "
            "cost total",
            rows,
        ),
        f"Sweep cost: {f'${total:.4f}' if priced else 'no prices given'}.",
        "",
    ]


def headroom_section(hr: dict) -> list[str]:
    """The Headroom section from :func:`benchmarks.headroom.headroom`'s data."""
    if not hr.get("backends") and not hr.get("beaten"):
        return []
    lines = [
        "## Headroom: between the fixed spec (0) and the oracle (100)",
        "",
        "Per cell: headroom = IAE(spec over the backend) − IAE(oracle over it), the IAE "
        "against the operator's target; a configuration's score = 100 × captured, captured = "
        f"(IAE(spec) − IAE(config)) / headroom. {hr['method']}. The oracle is a search with "
        "perfect foresight (docs/headroom.md): an estimate of the best achievable, not a proof.",
        "",
    ]
    for label, b in hr["backends"].items():
        lines += _headroom_backend(label, b)
    if hr.get("sensitivity"):
        rows = [
            [r["oracle"], r["variant"], r["submetric"].replace("_", " "), r["cells"], r["p95"],
             r["p95_variant"], _signed(100 * r["change"])]
            for r in hr["sensitivity"]
        ]  # fmt: skip
        lines += [
            "### The search budget's sensitivity",
            "",
            "Headline P95 of the IAE (failed cells = ∞) of the default oracle and of a budget "
            "variant (docs/headroom.md), on the cells both ran.",
            "",
            *_table(
                "oracle | variant | sub-metric | cells | P95 | P95 (variant) | change (%)", rows
            ),
        ]
    return lines + _beaten_lines(hr)


def _headroom_backend(label: str, b: dict) -> list[str]:
    rows = [
        [sm.replace("_", " "), f"{v['with_headroom']}/{v['cells']}", v["headroom"], v["relative"]]
        for sm, v in b["summary"].items()
    ]
    none = ", ".join(b["no_headroom"]) or "none"
    lines = [
        f"### {label}: {b['spec']} = 0, {b['oracle']} = 100 ({b['protocol']} protocol)",
        "",
        *_table("sub-metric | cells with headroom | Σ headroom | Σ headroom / Σ IAE(spec)", rows),
        f"No headroom (left out of every capture): {none}.",
        "",
    ]
    caps = []
    for c, per in b["configs"].items():
        for sm, r in per.items():
            if r["captured"] is None:
                caps.append([c, sm.replace("_", " "), "no headroom", "–", "–", "–", "–"])
                continue
            ci = (
                "–"
                if r["score_ci"] is None
                else f"[{_signed(r['score_ci'][0])}, {_signed(r['score_ci'][1])}]"
            )
            caps.append(
                [
                    c,
                    sm.replace("_", " "),
                    _signed(r["score"]),
                    ci if not r["note"] else f"{ci} ({r['note']})",
                    f"{r['used']}/{r['cells']} ({r['excluded_no_headroom']} no headroom)",
                    r["failed_cells"],
                    _signed(100 * r["captured_finite"]),
                ]
            )
    if caps:
        lines += _table(
            "config | sub-metric | score (100 × captured) | 95 % CI | cells used | failed cells | "
            "score over completed cells",
            caps,
        )
    for c, why in b["not_comparable"].items():
        lines.append(f"- {c}: not normalized here ({why}).")
    lines += ["", *_headroom_maps(b)]
    return lines


def _headroom_maps(b: dict) -> list[str]:
    """The regime map: per OP the relative headroom beside each configuration's score."""
    lines = []
    for sm, m in b["maps"].items():
        configs = list(m["captured"])
        rows = [
            [op, m["headroom"][op], rel, *[_score(m["captured"][c].get(op)) for c in configs]]
            for op, rel in m["relative_headroom"].items()
        ]
        lines += [
            f"Regime map, {sm.replace('_', ' ')}: per OP the headroom Σ over the arms, the same "
            "over Σ IAE(spec), and each configuration's score there (– : no headroom there).",
            "",
            *_table(" | ".join(["F/zF", "headroom", "relative headroom", *configs]), rows),
        ]
    return lines


def _score(cap) -> str:
    return "–" if cap is None else _signed(100 * cap)


def _signed(v) -> str:
    """:func:`fmt`, with −∞ said (a capture on failed cells)."""
    return "−∞" if isinstance(v, float) and v == -math.inf else fmt(v)


def _beaten_lines(hr: dict) -> list[str]:
    checked = ", ".join(
        f"{o} vs {', '.join(f'{c} ({n})' for c, n in d.items()) or 'nothing'}"
        for o, d in hr["checked"].items()
    )
    lines = ["### Checks on the oracle", "", f"Cells compared: {checked or 'none'}.", ""]
    pairs = hr.get("beaten_by_oracles", [])
    others = {(p["oracle"], p["config"]) for p in pairs}
    rows = [
        [r["oracle"], r["config"], r["cell"], r["seed"], r["iae"], r["oracle_iae"], 100 * r["by"]]
        for r in hr["beaten"]
        if (r["oracle"], r["config"]) not in others
    ]
    if rows:
        lines += [
            f"{len(rows)} cells where a configuration beat the oracle (IAE lower by more than "
            "the integration tolerance): each is a flaw of the search.",
            "",
            *_table("oracle | config | cell | seed | IAE | oracle's IAE | lower by (%)", rows),
        ]
    else:
        lines += ["No configuration but another oracle beat an oracle on any cell compared.", ""]
    if pairs:
        lines += [
            "Against the other oracles (the safe one, budget variants): a cell where one is "
            "lower is a flaw of the search too (every cell in report.json).",
            "",
            *_table(
                "oracle | other oracle | cells compared | cells lower | largest (%)",
                [
                    [p["oracle"], p["config"], p["cells"], p["beaten"], 100 * p["max_by"]]
                    for p in pairs
                ],
            ),
        ]
    return lines


def _figures_section(figs: list[Path]) -> list[str]:
    lines = ["## Figures", ""]
    for p in figs:
        lines += [f"![{p.stem}]({p.name})", "", f"*{CAPTIONS.get(p.stem, p.stem)}*", ""]
    return lines


def write_report(root: str | Path, *more: str | Path, out: str | Path | None = None) -> dict:
    """Write ``report.md``, ``report.json``, the figures and ``cells.parquet`` into ``out``
    (default ``ROOT/report``). With ``more`` directories, one report over all of them — the
    same suite and conditions, configurations run apart (:class:`~benchmarks.store.SweepSet`);
    ``out`` is then required."""
    if more and out is None:
        raise SweepSetError("a report over several sweep directories needs out= (--out)")
    store = SweepSet([root, *more]) if more else Store(root)
    records = store.records()
    if not records:
        raise RuntimeError(f"{root} has no finished cells to report on")
    summary = summarize(records)
    summary["headroom"] = headroom(records)
    out = Path(out) if out is not None else Path(root) / "report"
    out.mkdir(parents=True, exist_ok=True)
    # figures show the tables' cells (the exact column's when a sweep ran several conditions)
    shown = [r for r in records if condition_of(r) == "exact"] or records
    figs = all_figures(store, shown, summary=summary, out=out)
    summary["figures"] = [p.name for p in figs]
    (out / "report.json").write_text(json.dumps(json_safe(summary), indent=1, default=str))
    suite = store.manifest().get("sweep", {}).get("suite", "?")
    lines = [
        f"# columna-gym sweep report: {suite}",
        "",
        f"{summary['cells']} cells of {len(summary['configs'])} configurations.",
        "",
        *_run_section(store, records, summary),
        *_per_arm_section(summary),
        *_headline_section(summary),
        *_ratio_section(summary),
        *_outcome_section(summary),
        *_gate_section(summary),
        *_lever_section(summary),
        *_filter_section(summary),
        *_condition_section(summary),
        *headroom_section(summary.get("headroom", {})),
        *_wallclock_section(summary),
        *_llm_section(summary.get("llm", {})),
        f"linearization_consistency = {summary['linearization_consistency']:.5f}",
        "",
        *_figures_section(figs),
    ]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    try:
        records_to_parquet(records, out / "cells.parquet")  # the records read above
    except ImportError:
        pass
    return summary
