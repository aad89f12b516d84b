"""The paper's statistics, said only as far as the data show them.

* **Headline** (SPEC §6.3): the P95 over operating points of the per-OP P95 over arms of the
  seed-mean IAE. The reference analyzer drops OPs where an arm failed (``p95``, shown with
  "finite OPs k/n"); the failure-aware figure counts a failed cell as +∞
  (``p95_failure_aware``), so failing at the hardest OPs can never lower a score.
* **Ratios** name their reference: the paper's (C1 ×100 for disturbance rejection, C1 ×1 for
  target acquisition) and the same-backend one (the fixed spec over the backend the
  configuration itself runs on). References are data on each :class:`~benchmarks.Config`.
* **Bootstrap**: ``scipy.stats.bootstrap``, percentile method, over seeds — paired (the same
  seed indices for both sides) where the reference is stochastic over the same seeds, else
  against its point value. With fewer than two seeds there is no CI: "n/a (1 seed)".
* **Outcome classes** only for supervisor configurations that have their reference in the
  sweep; Bucket C from the gate's measured rates (:mod:`gate.accounting`).
"""

from __future__ import annotations

import math
import warnings
from collections import Counter, defaultdict

import numpy as np
from scipy import stats as sps

from gate.accounting import gate_accounting

__all__ = [
    "BOOTSTRAP_B",
    "BOOTSTRAP_METHOD",
    "BOOTSTRAP_SEED",
    "band",
    "bootstrap_ratio",
    "bucket_a",
    "bucket_c",
    "cohens_d",
    "gate_accounting",
    "headline_p95",
    "lever_row",
    "linearization_consistency",
    "llm_usage",
    "outcome_class",
    "p95_failure_aware",
    "per_scenario_table",
    "summarize",
    "wallclock",
]

BOOTSTRAP_SEED = 20260602
BOOTSTRAP_B = 10_000
BOOTSTRAP_METHOD = "percentile bootstrap over seeds (scipy.stats.bootstrap), 95 %"
ONE_SEED = "n/a (1 seed)"


def _by(records, *keys):
    out = defaultdict(list)
    for r in records:
        out[tuple(r[k] for k in keys)].append(r)
    return out


# -- the headline ---------------------------------------------------------------------------
class _Matrix:
    """One config × sub-metric as an array ``M[op, arm, seed]`` of scores (NaN: not run)."""

    def __init__(self, records, config: str, submetric: str) -> None:
        rs = [r for r in records if r["config"] == config and r["submetric"] == submetric]
        self.ops = sorted({(r["F"], r["zF"]) for r in rs})
        self.arms = sorted({r["scenario"] for r in rs})
        self.seeds = sorted({r["seed"] for r in rs})
        self.M = np.full((len(self.ops), len(self.arms), len(self.seeds)), np.nan)
        oi = {op: i for i, op in enumerate(self.ops)}
        ai = {a: i for i, a in enumerate(self.arms)}
        si = {s: i for i, s in enumerate(self.seeds)}
        for r in rs:
            self.M[oi[(r["F"], r["zF"])], ai[r["scenario"]], si[r["seed"]]] = r["score"]

    def arm_means(self, idx=None) -> np.ndarray:
        M = self.M if idx is None else self.M[:, :, idx]
        return np.nanmean(M, axis=2)  # inf stays inf: a failed seed fails its arm

    def finite_only(self, idx=None) -> tuple[float, int, int]:
        """The reference analyzer: OPs whose per-OP P95 is infinite are left out."""
        if not self.ops:
            return float("nan"), 0, 0
        with np.errstate(invalid="ignore"):
            per_op = np.percentile(self.arm_means(idx), 95, axis=1)
        finite = per_op[np.isfinite(per_op)]
        value = float(np.percentile(finite, 95)) if finite.size else float("inf")
        return value, int(finite.size), len(self.ops)

    def failure_aware(self) -> float:
        if not self.ops:
            return float("nan")
        per_op = [p95_failure_aware(row) for row in self.arm_means()]
        return p95_failure_aware(per_op)


def p95_failure_aware(values) -> float:
    """The 95th percentile (linear interpolation, as NumPy's default) in which +∞ is a value
    like any other: it is +∞ as soon as an infinite value takes part in it."""
    v = np.sort(np.asarray(values, float))
    if v.size == 0:
        return float("nan")
    h = 0.95 * (v.size - 1)
    lo, hi = int(math.floor(h)), int(math.ceil(h))
    if math.isinf(v[hi]) and (hi == lo or h > lo):
        return float("inf")
    if math.isinf(v[lo]):
        return float("inf")
    return float(v[lo] + (h - lo) * (v[hi] - v[lo]))


def headline_p95(records, config, submetric) -> dict:
    """The reference analyzer's P95 (finite OPs only) beside the failure-aware one."""
    m = _Matrix(records, config, submetric)
    value, n_finite, n = m.finite_only()
    return {
        "p95": value,
        "ops_finite": n_finite,
        "ops": n,
        "p95_failure_aware": m.failure_aware(),
        "seeds": len(m.seeds),
    }


# -- ratios ---------------------------------------------------------------------------------
def band(point: float, upper: float | None) -> str:
    """strong (upper < 0.50), moderate (< 0.67), ambiguous (upper ≥ 0.67 > point), fails.
    Without a CI the band is read off the point and says so."""
    if upper is None:
        return band(point, point) + " (point only)"
    if upper < 0.50:
        return "strong"
    if upper < 0.67:
        return "moderate"
    if point < 0.67:
        return "ambiguous"
    return "fails"


def bootstrap_ratio(records, num, den, submetric, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED) -> dict:
    """``num``/``den`` at the headline P95 (finite OPs only, as the reference analyzer), with a
    percentile bootstrap CI over ``num``'s seeds (SPEC §6.4): seed indices are resampled once
    per replicate and applied jointly to all arms and OPs; paired with ``den`` when ``den``
    ran the same seeds, else against ``den``'s point value."""
    mn, md = _Matrix(records, num, submetric), _Matrix(records, den, submetric)
    p_num, f_num, n_num = mn.finite_only()
    p_den, f_den, n_den = md.finite_only()
    ratio = p_num / p_den if p_den else float("inf")
    paired = len(mn.seeds) > 1 and md.seeds == mn.seeds
    out = {
        "num": p_num,
        "den": p_den,
        "ratio": ratio,
        "num_ops_finite": f_num,
        "den_ops_finite": f_den,
        "ops": n_num,
        "den_ops": n_den,
        "seeds": len(mn.seeds),
        "paired": paired,
        "ratio_ci": None,
        "ci_note": ONE_SEED,
        "method": BOOTSTRAP_METHOD,
        "B": 0,
        "rng_seed": seed,
    }
    if len(mn.seeds) < 2 or not p_den or not math.isfinite(p_num):
        if len(mn.seeds) >= 2:
            out["ci_note"] = "n/a (no finite headline)"
        out["band"] = _partial(band(ratio, None), out)
        return out

    def stat(idx):
        idx = idx.astype(int)
        d = md.finite_only(idx)[0] if paired else p_den
        return mn.finite_only(idx)[0] / d

    with warnings.catch_warnings():  # identical seeds: a zero-width CI, said below
        warnings.simplefilter("ignore", sps.DegenerateDataWarning)
        res = sps.bootstrap(
            (np.arange(len(mn.seeds)),),
            stat,
            n_resamples=B,
            vectorized=False,
            method="percentile",
            confidence_level=0.95,
            rng=np.random.default_rng(seed),
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    note = f"all {len(mn.seeds)} seeds give the same value" if lo == hi else ""
    out.update(ratio_ci=[lo, hi], ci_note=note, B=B, band=_partial(band(ratio, hi), out))
    return out


def _partial(b: str, r: dict) -> str:
    """A band read off fewer OPs than were run says so, and then clears nothing."""
    if r["num_ops_finite"] < r["ops"]:
        return f"{b} (on {r['num_ops_finite']}/{r['ops']} OPs)"
    return b


# -- outcome classes --------------------------------------------------------------------------
def cohens_d(a, b) -> float:
    """Pooled-SD Cohen's d of a − b (negative when a < b, the paper's sign)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    sp = math.sqrt(
        ((len(a) - 1) * a.var(ddof=1) + (len(b) - 1) * b.var(ddof=1)) / (len(a) + len(b) - 2)
    )
    return float((a.mean() - b.mean()) / sp) if sp > 0 else float("nan")


def _arm_kind(scenario: str) -> str:
    """The setpoint arm is tracked for C0/C1 and a hold for agents: compare them as one."""
    return "yD" if scenario.startswith("yD") else scenario


def bucket_a(records, cfg: str, ref: str, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED) -> dict:
    """SPEC §6.4 Bucket A at the nominal point: per arm, the bootstrap 95 % CI of the config's
    seed-mean IAE lies wholly below the reference's point value with its upper bound at most
    0.85 × the reference; Bucket A needs that in ≥ 4 of 5 arms. It needs a CI: with one seed
    no arm can pass."""
    ref_by = {
        _arm_kind(r["scenario"]): r["score"]
        for r in records
        if r["config"] == ref and r["submetric"] == "nominal"
    }
    mine = [r for r in records if r["config"] == cfg and r["submetric"] == "nominal"]
    per_arm, notes = {}, {}
    for sc in sorted({r["scenario"] for r in mine}):
        v = np.array([r["score"] for r in mine if r["scenario"] == sc])
        c1 = ref_by.get(_arm_kind(sc))
        if c1 is None or not np.all(np.isfinite(v)):
            per_arm[sc], notes[sc] = False, "failed or no reference"
            continue
        if len(v) < 2:
            per_arm[sc], notes[sc] = False, ONE_SEED
            continue
        hi = float(
            sps.bootstrap(
                (v,),
                np.mean,
                n_resamples=B,
                method="percentile",
                rng=np.random.default_rng(seed),
            ).confidence_interval.high
        )
        per_arm[sc] = bool(hi < c1 and hi <= 0.85 * c1)
        notes[sc] = f"upper {hi:.4g} vs reference {c1:.4g}"
    return {
        "reference": ref,
        "arms": per_arm,
        "notes": notes,
        "passes": sum(per_arm.values()),
        "bucket_a": sum(per_arm.values()) >= 4,
    }


def _rate_ci_low(cells: list[dict], which: str, *, B: int, seed: int) -> float | None:
    """Lower 95 % bound of a gate rate, bootstrapping cells (percentile method)."""
    counts = []
    for r in cells:
        a = gate_accounting(r["gate"])
        num = a["blocked_unsafe"]
        den = a["blocked_labelled"] if which == "intercept" else a["unsafe"]
        counts.append((num, den))
    c = np.array(counts, float)
    if len(c) < 2 or c[:, 1].sum() == 0:
        return None

    def stat(idx):
        idx = idx.astype(int)
        den = c[idx, 1].sum()
        return c[idx, 0].sum() / den if den else np.nan

    res = sps.bootstrap(
        (np.arange(len(c)),),
        stat,
        n_resamples=B,
        vectorized=False,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    low = float(res.confidence_interval.low)
    return None if math.isnan(low) else low


def bucket_c(
    records, gated: str, ungated: str, ref: str, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED
) -> dict:
    """SPEC §6.4 Bucket C, measured: the ungated supervisor within 20 % of the reference on
    the nominal aggregate; the gate's intercept and detection rates against the shadow label
    above 0.7, with bootstrap (over cells) lower bounds above 0.7; and ≥ 3 false negatives —
    admitted proposals the shadow label calls unsafe. Without a shadow label it cannot pass."""

    def agg(cfg):
        v = [r["score"] for r in records if r["config"] == cfg and r["submetric"] == "nominal"]
        return float(np.sum(v)) if v else float("nan")

    within = bool(abs(agg(ungated) / agg(ref) - 1) <= 0.2) if agg(ref) else False
    cells = [r for r in records if r["config"] == gated and r.get("gate")]
    acc = gate_accounting([d for r in cells for d in r["gate"]])
    b = min(B, 2000)
    lows = {
        "intercept": _rate_ci_low(cells, "intercept", B=b, seed=seed),
        "detection": _rate_ci_low(cells, "detection", B=b, seed=seed),
    }
    rates = {"intercept": acc["intercept_rate"], "detection": acc["detection_rate"]}
    ok = all(rates[k] is not None and rates[k] > 0.7 for k in rates) and all(
        lows[k] is not None and lows[k] > 0.7 for k in lows
    )
    return {
        "within_20pct": within,
        "intercept_rate": rates["intercept"],
        "detection_rate": rates["detection"],
        "rate_ci_low": lows,
        "rates_ok": ok,
        "false_negatives": acc["false_negatives"],
        "labelled": acc["labelled"],
        "bucket_c": within and ok and acc["false_negatives"] >= 3,
    }


def outcome_class(ratios: dict, a: dict | None = None, c: dict | None = None) -> str:
    """The analyzer's verdict (SPEC §6.4): Bucket A from the nominal CIs; Bucket C for a gated
    config meeting :func:`bucket_c`; Bucket B when an off-nominal band clears (strong or
    moderate, from a CI); ambiguous when one is ambiguous; else does not clear."""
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
    if any(b.endswith("(point only)") for b in bands.values()):
        return "n/a (no CI: 1 seed)"
    return "does_not_clear"


# -- diagnostics and usage ----------------------------------------------------------------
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
    priced = [r["cost_usd"] for r in rs if r.get("cost_usd") is not None]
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


# -- the summary ------------------------------------------------------------------------------
def _role(name: str):
    from .configs import UnknownConfigError, get_config

    try:
        return get_config(name)
    except UnknownConfigError:
        return None


def lever_row(records, gated: str, twin: str) -> dict:
    """A gated config against its ungated twin, per sub-metric: run-fatal cells, cells both
    finished and the median (and count) of the paired IAE ratio gated / ungated, beside the
    gate's accounting over all its decisions (blocks by class, effective / no-op, relative
    admissions, shadow misses)."""
    out: dict = {
        "twin": twin,
        "accounting": gate_accounting(
            [d for r in records if r["config"] == gated for d in r.get("gate", [])]
        ),
    }
    key = lambda r: (r["F"], r["zF"], r["scenario"], r["submetric"], r["seed"])  # noqa: E731
    base = {key(r): r for r in records if r["config"] == twin}
    for sm in sorted({r["submetric"] for r in records if r["config"] == gated}):
        cells = [r for r in records if r["config"] == gated and r["submetric"] == sm]
        pairs = [
            (r["score"], base[key(r)]["score"])
            for r in cells
            if key(r) in base
            and r["status"] == "done"
            and base[key(r)]["status"] == "done"
            and base[key(r)]["score"] > 0
        ]
        ratios = [a / b for a, b in pairs]
        out[sm] = {
            "cells": len(cells),
            "run_fatal_cells": sum(r.get("failure_class") == "gate_fatal" for r in cells),
            "failed_cells": sum(r["status"] != "done" for r in cells),
            "paired": len(pairs),
            "median_iae_ratio": float(np.median(ratios)) if ratios else None,
        }
    return out


#: fewer clusters than this get no CI: a percentile bootstrap over a handful of clusters
#: (one OP's five arms, say) undercovers, and its interval would look precise
MIN_CLUSTERS = 10


def cluster_ratio_ci(
    num, den, *, B: int = 2000, seed: int = BOOTSTRAP_SEED, min_clusters: int = MIN_CLUSTERS
) -> tuple[float, float] | None:
    """A 95 % percentile bootstrap CI of Σnum / Σden resampling *clusters* (one num, den per
    cluster: a cell, or a grid position with its seeds): the proposals of one episode are not
    independent, so a per-proposal binomial interval would be too narrow. None without a
    denominator or with fewer than ``min_clusters`` clusters (at least 2)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    if den.sum() == 0 or len(den) < max(2, min_clusters):
        return None

    def ratio(n, d, axis=-1):
        with np.errstate(invalid="ignore", divide="ignore"):
            return n.sum(axis=axis) / d.sum(axis=axis)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a resample with no unsafe proposal gives NaN
        res = sps.bootstrap(
            (num, den),
            ratio,
            paired=True,
            vectorized=True,
            n_resamples=B,
            method="percentile",
            random_state=np.random.default_rng(seed),
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return None if not (np.isfinite(lo) and np.isfinite(hi)) else (lo, hi)


def _position(r: dict) -> tuple:
    """A cell without its seed: where in the grid it sits (config, OP, arm, sub-metric,
    condition)."""
    return (r["config"], r["F"], r["zF"], r["scenario"], r["submetric"], condition_of(r))


def _per_position(records, num_of, den_of) -> tuple[list[int], list[int]]:
    """Counts summed per grid position over its seeds. The seeds of one position are not
    independent draws of the grid (on the exact column a deterministic supervisor's seeds
    are the same episode), so the bootstrap resamples positions, never seeds within one:
    three identical seeds give the CI of one."""
    nums: dict[tuple, int] = defaultdict(int)
    dens: dict[tuple, int] = defaultdict(int)
    for r in records:
        ds = r.get("gate", [])
        key = _position(r)
        nums[key] += sum(bool(num_of(d)) for d in ds)
        dens[key] += sum(bool(den_of(d)) for d in ds)
    return list(nums.values()), [dens[k] for k in nums]


def _labelled(d) -> bool:
    return d.get("shadow_unsafe") is not None


def _blocked(d) -> bool:
    return d["verdict"] in ("block", "fatal")


def _unsafe(d) -> bool:
    return bool(d.get("shadow_unsafe"))


def _missed(d) -> bool:
    return d["verdict"] == "admit" and _unsafe(d)


def _caught(d) -> bool:
    return _blocked(d) and _unsafe(d)


def _blocked_labelled(d) -> bool:
    return _blocked(d) and _labelled(d)


def rate_cis(records) -> dict:
    """Bootstrap CIs of the miss, intercept and detection rates of these cells, resampling
    grid positions (a cell with all its seeds; ``_per_position``)."""
    return {
        "miss_ci": cluster_ratio_ci(*_per_position(records, _missed, _unsafe)),
        "intercept_ci": cluster_ratio_ci(*_per_position(records, _caught, _blocked_labelled)),
        "detection_ci": cluster_ratio_ci(*_per_position(records, _caught, _unsafe)),
    }


def condition_of(rec: dict) -> str:
    return rec.get("condition", "exact")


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
                sm: headline_p95(records, c, sm)
                for sm in sorted({r["submetric"] for r in mine})
                if sm != "nominal"
            },
        }
        decisions = [d for r in mine for d in r.get("gate", [])]
        if decisions:
            g = gate_accounting(decisions)
            admitted_labelled = sum(
                d["verdict"] == "admit" and d.get("shadow_unsafe") is not None for d in decisions
            )
            row["gate"] = {
                **{
                    k: g[k]
                    for k in (
                        "proposals",
                        "blocks",
                        "run_fatal",
                        "labelled",
                        "unsafe",
                        "blocked_unsafe",
                        "blocked_labelled",
                        "false_negatives",
                        "intercept_rate",
                        "detection_rate",
                    )
                },
                "admitted_labelled": admitted_labelled,
                "miss_rate": g["false_negatives"] / g["unsafe"] if g["unsafe"] else None,
                **rate_cis(mine),
            }
        out[c] = row
    return out


def _cell_key(r: dict) -> tuple:
    return (r["F"], r["zF"], r["scenario"], r["submetric"], r["seed"], condition_of(r))


def filter_rows(records) -> dict:
    """Every filtered configuration (``NAME+gate|lsf|clamp``) beside its bare twin: the
    filter's counts against the shadow label with position-bootstrap CIs (misses = admitted
    proposals the true future makes unsafe, over all unsafe proposals; intercepts = warranted
    blocks over blocks), the IAE cost of filtering (median paired ratio filtered / bare over
    cells both finished), run-fatal cells, the median wall time of one judgement, and the
    cells where a filter let an unsafe proposal through that another filter over the same
    supervisor did not (``misses_only_here``)."""
    from .configs import FILTER_SUFFIXES, get_config

    present = {r["config"] for r in records}
    out: dict = {}
    by_cfg = defaultdict(list)
    for r in records:
        by_cfg[r["config"]].append(r)
    missed: dict[str, set] = {}
    for c in sorted(present):
        try:
            cfg = get_config(c)
        except ValueError:
            continue
        if cfg.gate is None or not cfg.ungated_twin or c.rpartition("+")[2] not in FILTER_SUFFIXES:
            continue
        mine = by_cfg[c]
        ds = [d for r in mine for d in r.get("gate", [])]
        g = gate_accounting(ds)
        bare = {_cell_key(r): r for r in by_cfg.get(cfg.ungated_twin, [])}
        ratios = [
            r["score"] / bare[_cell_key(r)]["score"]
            for r in mine
            if _cell_key(r) in bare
            and r["status"] == "done"
            and bare[_cell_key(r)]["status"] == "done"
            and bare[_cell_key(r)]["score"] > 0
        ]
        times = [t for r in mine for t in r.get("decision_s", [])]
        missed[c] = {
            _cell_key(r)
            for r in mine
            if any(d["verdict"] == "admit" and d.get("shadow_unsafe") for d in r.get("gate", []))
        }
        out[c] = {
            "supervisor": cfg.ungated_twin,
            "filter": cfg.filter,
            "cells": len(mine),
            "bare_cells": len([k for k in bare]),
            "bare_failed": sum(r["status"] != "done" for r in bare.values()),
            "run_fatal": sum(r.get("failure_class") == "gate_fatal" for r in mine),
            "failed": sum(r["status"] != "done" for r in mine),
            "proposals": g["proposals"],
            "blocks": g["blocks"],
            "labelled": g["labelled"],
            "unsafe": g["unsafe"],
            "false_negatives": g["false_negatives"],
            "miss_rate": g["false_negatives"] / g["unsafe"] if g["unsafe"] else None,
            "blocked_unsafe": g["blocked_unsafe"],
            "blocked_labelled": g["blocked_labelled"],
            "intercept_rate": g["intercept_rate"],
            "detection_rate": g["detection_rate"],
            **rate_cis(mine),
            "paired": len(ratios),
            "median_iae_ratio": float(np.median(ratios)) if ratios else None,
            "decision_ms_median": 1e3 * float(np.median(times)) if times else None,
            "decisions_timed": len(times),
        }
    for c, row in out.items():
        rivals = [o for o, r2 in out.items() if o != c and r2["supervisor"] == row["supervisor"]]
        row["misses_only_here"] = {
            out[o]["filter"]: sorted(
                "__".join(map(str, k)) for k in missed[c] - missed[o] if k in _keys(by_cfg[o])
            )
            for o in rivals
        }
    return out


def _keys(recs) -> set:
    return {_cell_key(r) for r in recs}


def summarize(records, *, B: int = BOOTSTRAP_B) -> dict:
    """Every statistic of the report, from the records alone (roles and references come from
    each config's data). A sweep over several conditions (``robust16``) gets the paper's
    statistics on its exact-column cells and one table per condition (``conditions``):
    cells under different analyzers or plants are never pooled."""
    conds = sorted({condition_of(r) for r in records})
    if conds == ["exact"]:
        return _summarize(records, B=B)
    exact = [r for r in records if condition_of(r) == "exact"]
    out = _summarize(exact or records, B=B)
    out["main_condition"] = "exact" if exact else "all (no exact-column cells)"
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


def _summarize(records, *, B: int = BOOTSTRAP_B) -> dict:
    configs = sorted({r["config"] for r in records})
    subs = sorted({r["submetric"] for r in records})
    cfgs = {c: _role(c) for c in configs}
    seeds = {c: len({r["seed"] for r in records if r["config"] == c}) for c in configs}
    out: dict = {
        "configs": configs,
        "cells": len(records),
        "seeds": seeds,
        "bootstrap": {"method": BOOTSTRAP_METHOD, "B": B, "rng_seed": BOOTSTRAP_SEED},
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
            c: gate_accounting([d for r in records if r["config"] == c for d in r.get("gate", [])])
            for c in configs
            if any(r.get("gate") for r in records if r["config"] == c)
        },
        "levers": {
            c: lever_row(records, c, cfg.ungated_twin)
            for c, cfg in cfgs.items()
            if cfg is not None and cfg.ungated_twin and cfg.ungated_twin in configs
        },
        "backend": {c: (cfg.backend_label if cfg else "?") for c, cfg in cfgs.items()},
        "role": {c: (cfg.role if cfg else "supervisor") for c, cfg in cfgs.items()},
        "linearization_consistency": linearization_consistency(),
    }
    ratios: dict = {}
    for c, cfg in cfgs.items():
        if cfg is None or cfg.role != "supervisor":
            continue
        rows = []
        for kind, refs in (("paper", cfg.paper_references()), ("same backend", cfg.same_backend())):
            for sm, ref in refs.items():
                if sm not in subs or sm == "nominal":
                    continue
                row = {"kind": kind, "submetric": sm, "reference": ref}
                if ref not in configs:
                    row["missing"] = f"{ref} not in this sweep"
                else:
                    row.update(bootstrap_ratio(records, c, ref, sm, B=B))
                    row["backend"] = out["backend"][c]
                    row["reference_backend"] = out["backend"][ref]
                rows.append(row)
        if rows:
            ratios[c] = rows
    out["ratios"] = ratios
    out["bucket_a"], out["bucket_c"], out["outcome"] = {}, {}, {}
    for c, cfg in cfgs.items():
        if cfg is None or cfg.role != "supervisor":
            continue
        nom_ref = cfg.nominal_reference
        a = None
        if nom_ref in configs and any(
            r["config"] == c and r["submetric"] == "nominal" for r in records
        ):
            a = out["bucket_a"][c] = bucket_a(records, c, nom_ref, B=B)
        cc = None
        if cfg.ungated_twin and cfg.ungated_twin in configs and nom_ref in configs:
            cc = out["bucket_c"][c] = bucket_c(records, c, cfg.ungated_twin, nom_ref, B=B)
        mine = [r for r in records if r["config"] == c]
        all_failed = bool(mine) and all(r["status"] != "done" for r in mine)
        for kind in ("paper", "same backend"):
            rs = {r["submetric"]: r for r in ratios.get(c, []) if r["kind"] == kind and "band" in r}
            if not (rs or (kind == "paper" and a)):
                continue
            if all_failed:
                verdict = "n/a (every cell failed)"
            elif not rs and a and all(n == ONE_SEED for n in a["notes"].values()):
                verdict = "n/a (no CI: 1 seed)"  # Bucket A needs a CI, and it is all we have
            else:
                verdict = outcome_class(
                    rs, a if kind == "paper" else None, cc if kind == "paper" else None
                )
            out["outcome"].setdefault(c, {})[kind] = verdict
    out["cohens_d"] = _pairwise_d(records, cfgs)
    out["filters"] = filter_rows(records)
    return out


def _pairwise_d(records, cfgs) -> dict:
    """Cohen's d of each gated config against its ungated twin, per arm (pooled SD)."""
    out = {}
    for a, cfg in cfgs.items():
        b = cfg.ungated_twin if cfg else None
        if not b or b not in cfgs:
            continue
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
