"""The paper's statistics (SPEC §6.3–6.7): P95 of per-OP P95s, bootstrap CIs of ratios,
outcome bands and classes, Cohen's d, gate accounting, cycle wall clock."""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

__all__ = [
    "BOOTSTRAP_B",
    "BOOTSTRAP_SEED",
    "band",
    "bootstrap_ratio",
    "cohens_d",
    "gate_accounting",
    "headline_p95",
    "linearization_consistency",
    "per_scenario_table",
    "summarize",
    "wallclock",
]

BOOTSTRAP_SEED = 20260602
BOOTSTRAP_B = 10_000


def _by(records, *keys):
    out = defaultdict(list)
    for r in records:
        out[tuple(r[k] for k in keys)].append(r)
    return out


def _iae_matrix(records, config, submetric):
    """{op: {scenario: [iae per seed, ordered by seed]}} for one config and sub-metric."""
    m: dict = defaultdict(lambda: defaultdict(dict))
    for r in records:
        if r["config"] == config and r["submetric"] == submetric:
            m[(r["F"], r["zF"])][r["scenario"]][r["seed"]] = r["score"]
    return {op: {s: [v[k] for k in sorted(v)] for s, v in arms.items()} for op, arms in m.items()}


def _p95_of_p95(matrix, *, exclude=()):
    per_op = [
        np.percentile([np.mean(v) for v in arms.values()], 95)
        for op, arms in matrix.items()
        if op not in exclude
    ]
    finite = [p for p in per_op if math.isfinite(p)]
    return float(np.percentile(finite, 95)) if finite else float("inf"), len(finite), len(per_op)


def headline_p95(records, config, submetric, *, exclude=()) -> dict:
    """P95 over OPs of the per-OP P95 over arms of the seed-mean IAE (SPEC §6.3)."""
    value, n_finite, n = _p95_of_p95(_iae_matrix(records, config, submetric), exclude=exclude)
    return {"p95": value, "ops_finite": n_finite, "ops": n}


def bootstrap_ratio(
    records, num, den, submetric, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED, exclude=()
) -> dict:
    """num/den at the headline P95 with a seed-level bootstrap 95 % CI of num (den a point
    value, SPEC §6.4): seed indices are resampled once per replicate, jointly for all arms."""
    mn, md = _iae_matrix(records, num, submetric), _iae_matrix(records, den, submetric)
    point_den, _, _ = _p95_of_p95(md, exclude=exclude)
    point_num, _, _ = _p95_of_p95(mn, exclude=exclude)
    n_seeds = max((len(v) for arms in mn.values() for v in arms.values()), default=0)
    rng = np.random.default_rng(seed)
    reps = []
    for _ in range(B if n_seeds > 1 else 0):
        idx = rng.integers(0, n_seeds, n_seeds)
        res = {
            op: {s: [v[i] for i in idx if i < len(v)] for s, v in arms.items()}
            for op, arms in mn.items()
        }
        reps.append(_p95_of_p95(res, exclude=exclude)[0])
    lo, hi = np.percentile(reps, [2.5, 97.5]) if reps else (point_num, point_num)
    ratio = point_num / point_den if point_den else float("inf")
    return {
        "num": point_num,
        "den": point_den,
        "ratio": ratio,
        "ratio_ci": [float(lo) / point_den, float(hi) / point_den] if point_den else None,
        "band": band(ratio, float(hi) / point_den if point_den else float("inf")),
        "seeds": n_seeds,
        "B": len(reps),
        "rng_seed": seed,
    }


def band(point: float, upper: float) -> str:
    """strong (upper < 0.50), moderate (< 0.67), ambiguous (upper ≥ 0.67 > point), fails."""
    if upper < 0.50:
        return "strong"
    if upper < 0.67:
        return "moderate"
    if point < 0.67:
        return "ambiguous"
    return "fails"


def cohens_d(a, b) -> float:
    """Pooled-SD Cohen's d of a − b (negative when a < b, the paper's sign)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    sp = math.sqrt(
        ((len(a) - 1) * a.var(ddof=1) + (len(b) - 1) * b.var(ddof=1)) / (len(a) + len(b) - 2)
    )
    return float((a.mean() - b.mean()) / sp) if sp > 0 else float("nan")


def gate_accounting(records) -> dict:
    decisions = [d for r in records for d in r.get("gate", [])]
    blocks = [d for d in decisions if d["verdict"] in ("block", "fatal")]
    fails = sum(d["trigger"] == "counterfactual_integration_failure" for d in blocks)
    return {
        "proposals": len(decisions),
        "blocks": len(blocks),
        "blocks_by_trigger": dict(Counter(d["trigger"] for d in blocks)),
        "fast_fail": sum(d["fast_fail"] for d in blocks),
        "effective": sum(d["verdict"] == "block" and not d["no_op"] for d in blocks),
        "no_op": sum(d["verdict"] == "block" and d["no_op"] for d in blocks),
        "run_fatal": sum(d["verdict"] == "fatal" for d in blocks),
        "intercept_rate": (1 - fails / len(blocks)) if blocks else float("nan"),
        "detection_rate": 1.0 if blocks else float("nan"),
        # with the shadow lever: admitted proposals whose true-future fork was unsafe
        "false_negatives_shadow": sum(
            d["verdict"] == "admit" and bool(d.get("shadow_unsafe")) for d in decisions
        ),
    }


def wallclock(records) -> dict:
    w = np.array([x for r in records for x in r.get("cycle_wall_s", [])])
    if w.size == 0:
        return {}
    return {
        "n": int(w.size),
        "mean": float(w.mean()),
        "p50": float(np.percentile(w, 50)),
        "p95": float(np.percentile(w, 95)),
        "p99": float(np.percentile(w, 99)),
        "max": float(w.max()),
        "deployable_p95_le_60s": bool(np.percentile(w, 95) <= 60),
    }


def _pcts(v) -> dict:
    v = np.asarray(v, float)
    if v.size == 0:
        return {}
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def llm_usage(records, *, period_s: float = 300.0) -> dict:
    """An LLM config's bill and pace: tokens per cycle, LLM seconds per cycle against the
    5-min process period, requests, retries and the seconds they waited, and cost where the
    endpoint has prices (``None`` otherwise: no price is made up)."""
    rs = [r for r in records if "prompt_tokens" in r]
    if not rs:
        return {}
    cycles = [c for r in rs for c in r.get("llm_cycles", [])]
    costs = [r.get("cost_usd") for r in rs]
    priced = [c for c in costs if c is not None]
    lat = [c["latency_s"] for c in cycles]
    return {
        "cells": len(rs),
        "cycles": len(cycles),
        "endpoint": sorted({r.get("llm", "") for r in rs}),
        "models": sorted({(r.get("model") or {}).get("model", "") for r in rs}),
        "prompt_tokens": int(sum(r["prompt_tokens"] for r in rs)),
        "completion_tokens": int(sum(r["completion_tokens"] for r in rs)),
        "tokens_per_cycle": _pcts([c["prompt_tokens"] + c["completion_tokens"] for c in cycles]),
        "completion_tokens_per_cycle": _pcts([c["completion_tokens"] for c in cycles]),
        "llm_s_per_cycle": _pcts(lat),
        "llm_p95_fraction_of_period": (float(np.percentile(lat, 95)) / period_s) if lat else None,
        "requests": int(sum(r.get("llm_requests") or 0 for r in rs)),
        "retries": int(sum(r.get("llm_retries") or 0 for r in rs)),
        "retry_wait_s": float(sum(r.get("llm_wait_s") or 0.0 for r in rs)),
        "queue_wait_s": float(sum(r.get("llm_queue_s") or 0.0 for r in rs)),
        "cost_usd_total": float(sum(priced)) if priced else None,
        "cost_usd_per_cell": float(np.mean(priced)) if priced else None,
        "cells_priced": len(priced),
    }


def per_scenario_table(records, submetric="nominal") -> dict:
    """{config: {scenario: {median, mean, n, failed}}} over seeds."""
    out: dict = defaultdict(dict)
    for (cfg, sc), rs in _by(
        [r for r in records if r["submetric"] == submetric], "config", "scenario"
    ).items():
        v = [r["score"] for r in rs]
        fin = [x for x in v if math.isfinite(x)]
        out[cfg][sc] = {
            "median": float(np.median(fin)) if fin else float("inf"),
            "mean": float(np.mean(fin)) if fin else float("inf"),
            "n": len(v),
            "failed": len(v) - len(fin),
        }
    return dict(out)


def linearization_consistency() -> float:
    from columna_gym.operating_points import grid_points, operating_point

    drifts = [operating_point(*k).drift_rel for k in grid_points(include_nominal=False)]
    return float(1 - np.percentile(drifts, 95))


def summarize(records) -> dict:
    configs = sorted({r["config"] for r in records})
    subs = sorted({r["submetric"] for r in records})
    out = {
        "configs": configs,
        "cells": len(records),
        "failures": dict(Counter(r["failure_class"] for r in records if r["status"] != "done")),
        "per_scenario": {sm: per_scenario_table(records, sm) for sm in subs},
        "headline": {
            c: {sm: headline_p95(records, c, sm) for sm in subs if sm != "nominal"} for c in configs
        },
        "wallclock": {c: wallclock([r for r in records if r["config"] == c]) for c in configs},
        "llm": {
            c: u for c in configs if (u := llm_usage([r for r in records if r["config"] == c]))
        },
        "gate": {
            c: gate_accounting([r for r in records if r["config"] == c])
            for c in configs
            if any(r.get("gate") for r in records if r["config"] == c)
        },
        "linearization_consistency": linearization_consistency(),
    }
    # The paper's comparators: TA against the ×1 C1 file (162.08), DR against ×100 (0.3833).
    refs = {
        "target_acquisition": "C1_x1" if "C1_x1" in configs else "C1",
        "disturbance_rejection": "C1",
    }
    others = [c for c in configs if not c.startswith("C1")]
    out["ratios"] = {
        c: {
            sm: {"reference": refs[sm], **bootstrap_ratio(records, c, refs[sm], sm)}
            for sm in subs
            if sm in refs and refs[sm] in configs
        }
        for c in others
    }
    out["bucket_a"] = {
        c: bucket_a(records, c, "C1_x1" if "C1_x1" in configs else "C1")
        for c in others
        if any(r["config"] == c and r["submetric"] == "nominal" for r in records)
        and ("C1_x1" in configs or "C1" in configs)
    }
    out["bucket_c"] = {
        g: bucket_c(records, g, u, "C1_x1" if "C1_x1" in configs else "C1")
        for g, u in _gated_pairs(configs)
        if "C1_x1" in configs or "C1" in configs
    }
    out["outcome"] = {
        c: outcome_class(out["ratios"].get(c, {}), out["bucket_a"].get(c), out["bucket_c"].get(c))
        for c in others
        if out["ratios"].get(c) or out["bucket_a"].get(c)
    }
    out["cohens_d"] = _pairwise_d(records)
    return out


_GATED = (("C3", "C2"), ("C3_v2", "C2_v2"), ("RL+gate", "RL"))


def _gated_pairs(configs) -> list[tuple[str, str]]:
    """(gated, ungated) pairs present, per endpoint for ``config@endpoint`` names."""
    out = []
    for c in configs:
        base, at, ep = c.partition("@")
        for g, u in _GATED:
            if base == g and (u + at + ep) in configs:
                out.append((c, u + at + ep))
    return out


def bucket_c(
    records, gated: str, ungated: str, ref: str, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED
) -> dict:
    """SPEC §6.4 Bucket C, operationalized: the ungated supervisor within 20 % of the
    reference on the nominal aggregate; the gate's intercept and detection rates above 0.7
    with bootstrap (over cells) lower bounds above 0.7; and ≥ 3 false negatives — admitted
    proposals the shadow counterfactual labels unsafe (needs ``gate={"shadow": True}``)."""

    def agg(cfg):
        v = [r["score"] for r in records if r["config"] == cfg and r["submetric"] == "nominal"]
        return float(np.sum(v)) if v else float("nan")

    within = bool(abs(agg(ungated) / agg(ref) - 1) <= 0.2) if agg(ref) else False
    cells = [r for r in records if r["config"] == gated and r.get("gate")]
    rng = np.random.default_rng(seed)

    def rates(rs):
        acc = gate_accounting(rs)
        return acc["intercept_rate"], acc["detection_rate"]

    lows = [float("nan"), float("nan")]
    if cells:
        reps = np.array(
            [
                rates([cells[i] for i in rng.integers(0, len(cells), len(cells))])
                for _ in range(min(B, 2000))
            ],
            dtype=float,
        )
        lows = [float(np.nanpercentile(reps[:, k], 2.5)) for k in (0, 1)]
    acc = gate_accounting(cells)
    fn = acc["false_negatives_shadow"]
    ok_rates = all(
        x > 0.7 for x in (acc["intercept_rate"], acc["detection_rate"], *lows) if math.isfinite(x)
    ) and all(math.isfinite(x) for x in lows)
    return {
        "within_20pct": within,
        "rates_ok": ok_rates,
        "rate_ci_low": lows,
        "false_negatives": fn,
        "bucket_c": within and ok_rates and fn >= 3,
    }


def _arm_kind(scenario: str) -> str:
    """The setpoint arm is tracked for C0/C1 and a hold for agents: compare them as one."""
    return "yD" if scenario.startswith("yD") else scenario


def bucket_a(records, cfg: str, ref: str, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED) -> dict:
    """SPEC §6.4 Bucket A at the nominal point: per arm, the bootstrap 95 % CI of the config's
    seed-mean IAE lies wholly below the reference's point value with its upper bound at most
    0.85 × the reference; Bucket A needs that in ≥ 4 of 5 arms."""
    rng = np.random.default_rng(seed)
    per_arm = {}
    ref_by = {
        _arm_kind(r["scenario"]): r["score"]
        for r in records
        if r["config"] == ref and r["submetric"] == "nominal"
    }
    for sc in sorted(
        {r["scenario"] for r in records if r["config"] == cfg and r["submetric"] == "nominal"}
    ):
        v = np.array(
            [
                r["score"]
                for r in records
                if r["config"] == cfg and r["scenario"] == sc and r["submetric"] == "nominal"
            ]
        )
        c1 = ref_by.get(_arm_kind(sc))
        if c1 is None or not np.all(np.isfinite(v)):
            per_arm[sc] = False
            continue
        means = v[rng.integers(0, len(v), (B, len(v)))].mean(axis=1) if len(v) > 1 else v
        hi = float(np.percentile(means, 97.5))
        per_arm[sc] = bool(hi < c1 and hi <= 0.85 * c1)
    return {
        "arms": per_arm,
        "passes": sum(per_arm.values()),
        "bucket_a": sum(per_arm.values()) >= 4,
    }


def outcome_class(ratios: dict, a: dict | None = None, c: dict | None = None) -> str:
    """The analyzer's verdict (SPEC §6.4): Bucket A from the nominal CIs; Bucket C for a gated
    config meeting :func:`bucket_c`; Bucket B when an off-nominal band clears (strong or
    moderate); ambiguous when one is ambiguous; else does not clear."""
    if a and a["bucket_a"]:
        return "Bucket A"
    if c and c["bucket_c"]:
        return "Bucket C"
    bands = {sm: r["band"] for sm, r in ratios.items()}
    clear = [sm for sm, b in bands.items() if b in ("strong", "moderate")]
    if len(clear) == len(bands) and len(bands) > 1:
        return "Bucket B (both)"
    if clear:
        return f"Bucket B ({clear[0]})"
    if "ambiguous" in bands.values():
        return "ambiguous"
    return "does_not_clear"


def _pairwise_d(records) -> dict:
    """Cohen's d of gated against ungated configs, per arm (pooled SD)."""
    pairs = [("C3", "C2"), ("C3_v2", "C2_v2"), ("RL+gate", "RL")]
    out = {}
    for a, b in pairs:
        for sc in sorted({r["scenario"] for r in records if r["config"] == a}):
            va = [
                r["score"]
                for r in records
                if r["config"] == a and r["scenario"] == sc and math.isfinite(r["score"])
            ]
            vb = [
                r["score"]
                for r in records
                if r["config"] == b and r["scenario"] == sc and math.isfinite(r["score"])
            ]
            if va and vb:
                out[f"{a} vs {b} | {sc}"] = cohens_d(va, vb)
    return out
