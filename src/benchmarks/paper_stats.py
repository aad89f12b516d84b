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
  sweep; Bucket C from the gate's measured rates (:mod:`gate.accounting`), their CIs the
  report's, resampling grid positions (:func:`benchmarks.gate_stats.rate_cis`).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from gate.accounting import gate_accounting

from .bootstrap import (
    BOOTSTRAP_B,
    BOOTSTRAP_METHOD,
    BOOTSTRAP_SEED,
    CLUSTER_B,
    mean_ci,
    seed_bootstrap,
)
from .gate_stats import rate_cis

__all__ = [
    "ARM_GROUPS",
    "BOOTSTRAP_B",
    "BOOTSTRAP_METHOD",
    "BOOTSTRAP_SEED",
    "NO_REFERENCE",
    "ONE_SEED",
    "arm_group",
    "band",
    "bootstrap_ratio",
    "bucket_a",
    "bucket_c",
    "cohens_d",
    "group_value",
    "headline_p95",
    "outcome_class",
    "p95_failure_aware",
    "pairwise_d",
    "per_op_p95",
    "per_scenario_table",
]

ONE_SEED = "n/a (1 seed)"
#: the band of a ratio whose reference never finished (or did not run this sub-metric)
NO_REFERENCE = "n/a (reference has no finite headline)"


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
        return seed_means(self.M if idx is None else self.M[:, :, idx])

    def finite_only(self, idx=None) -> tuple[float, int, int]:
        """The reference analyzer: OPs whose per-OP P95 is infinite are left out."""
        if not self.ops:
            return float("nan"), 0, 0
        with np.errstate(invalid="ignore"):
            per_op = np.percentile(self.arm_means(idx), 95, axis=1)
        finite = per_op[np.isfinite(per_op)]
        value = float(np.percentile(finite, 95)) if finite.size else float("inf")
        return value, int(finite.size), len(self.ops)

    def per_op(self) -> list[float]:
        """Each OP's P95 over its arms of the mean over seeds (+∞ where an arm failed, NaN
        where one did not run)."""
        return [p95_failure_aware(row) for row in self.arm_means()]

    def failure_aware(self) -> float:
        return p95_failure_aware(self.per_op()) if self.ops else float("nan")

    def upper_p95(self, *, B: int, seed: int) -> float:
        """SPEC §6.4's value at the upper CI: the P95 over OPs of each OP's upper 95 %
        percentile-bootstrap bound of its P95 over arms, the seed indices resampled once per
        replicate and applied jointly to all arms (§6.7); over the OPs finite at the point,
        as :meth:`finite_only`."""
        rng = np.random.default_rng(seed)
        uppers = []
        for M_op in self.M:  # (arms, seeds)

            def p95(idx, axis=-1, M_op=M_op):
                with np.errstate(invalid="ignore"):
                    return np.percentile(seed_means(M_op[:, idx]), 95, axis=0)

            if np.isfinite(p95(np.arange(len(self.seeds)))):
                uppers.append(seed_bootstrap(len(self.seeds), p95, B=B, rng=rng)[1])
        return float(np.percentile(uppers, 95)) if uppers else float("inf")


def seed_means(M: np.ndarray) -> np.ndarray:
    """Means over the last axis (seeds) of the seeds that ran: +∞ stays +∞ (a failed seed
    fails its arm), NaN where none ran (an unfinished sweep). nanmean's own arithmetic
    (Σ / count), without its warning machinery on every bootstrap replicate."""
    ran = np.count_nonzero(~np.isnan(M), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):  # 0 / 0: no seed ran, NaN
        return np.nansum(M, axis=-1) / ran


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


def per_op_p95(records, config, submetric) -> dict[tuple[float, float], float]:
    """The headline's per-OP figure, keyed (F, zF): the P95 over arms of each arm's mean
    over seeds, +∞ where an arm failed (what the regime map draws)."""
    m = _Matrix(records, config, submetric)
    return dict(zip(m.ops, m.per_op(), strict=True))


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


def bootstrap_ratio(
    records, *, num: str, den: str, submetric: str, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED
) -> dict:
    """``num``/``den`` at the headline P95 (finite OPs only, as the reference analyzer).

    The band is read off ``ratio_upper``, SPEC §6.4's statistic: ``num`` at the upper CI
    (:meth:`_Matrix.upper_p95`, the P95 over OPs of the per-OP upper-CI P95s) over ``den``'s
    point value. ``ratio_ci`` is the ratio's own percentile bootstrap CI over ``num``'s seeds
    (seed indices resampled once per replicate, jointly over all arms and OPs; paired with
    ``den`` when ``den`` ran the same seeds). A reference with no finite, positive headline
    gives no ratio and no band."""
    mn, md = _Matrix(records, num, submetric), _Matrix(records, den, submetric)
    p_num, f_num, n_num = mn.finite_only()
    p_den, f_den, n_den = md.finite_only()
    den_ok = math.isfinite(p_den) and p_den > 0
    paired = len(mn.seeds) > 1 and md.seeds == mn.seeds
    out = {
        "num": p_num,
        "den": p_den,
        "ratio": p_num / p_den if den_ok else float("nan"),
        "num_ops_finite": f_num,
        "den_ops_finite": f_den,
        "ops": n_num,
        "den_ops": n_den,
        "seeds": len(mn.seeds),
        "paired": paired,
        "ratio_ci": None,
        "ratio_upper": None,
        "ci_note": ONE_SEED,
        "method": BOOTSTRAP_METHOD,
        "B": 0,
        "rng_seed": seed,
    }
    if not den_ok:
        out["ci_note"] = out["band"] = NO_REFERENCE
        return out
    if len(mn.seeds) < 2 or not math.isfinite(p_num):
        if len(mn.seeds) >= 2:
            out["ci_note"] = "n/a (no finite headline)"
        out["band"] = _partial(band(out["ratio"], None), out)
        return out

    def stat(idx, axis=-1):
        if idx.ndim > 1:  # scipy's batch of resamples: one at a time
            return np.array([stat(row) for row in idx])
        idx = idx.astype(int)
        d = md.finite_only(idx)[0] if paired else p_den
        return mn.finite_only(idx)[0] / d

    lo, hi = seed_bootstrap(len(mn.seeds), stat, B=B, rng=np.random.default_rng(seed))
    upper = mn.upper_p95(B=B, seed=seed) / p_den
    note = f"all {len(mn.seeds)} seeds give the same value" if lo == hi else ""
    if not math.isfinite(upper):  # a resample of only an arm's missing seeds: no bound
        upper, note = None, "upper n/a: seeds missing at some OPs (an unfinished sweep?)"
    out.update(ratio_ci=[lo, hi], ratio_upper=upper, ci_note=note, B=B)
    out["band"] = _partial(band(out["ratio"], upper), out)
    return out


def _partial(b: str, r: dict) -> str:
    """A band read off fewer OPs than were run, on either side, says so, and then clears
    nothing."""
    if r["num_ops_finite"] < r["ops"]:
        b = f"{b} (on {r['num_ops_finite']}/{r['ops']} OPs)"
    if r["den_ops_finite"] < r["den_ops"]:
        b = f"{b} (reference on {r['den_ops_finite']}/{r['den_ops']} OPs)"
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


#: the five arms of a nominal table and their labels, the setpoint arm merged: tracked
#: (0.99 → 0.995) for C0/C1, the undisturbed hold for agents, compared as one
ARM_GROUPS = {
    ("F_step_+20pct",): "F +20 %",
    ("F_step_-20pct",): "F −20 %",
    ("zF_step_+10pct",): "zF +10 %",
    ("zF_step_-10pct",): "zF −10 %",
    ("yD_track_+0p5pct", "yD_setpoint_+0p5pct"): "yD arm (tracked / hold)",
}


def arm_group(scenario: str) -> tuple[str, ...]:
    """The :data:`ARM_GROUPS` key ``scenario`` belongs to (itself alone if none)."""
    return next((g for g in ARM_GROUPS if scenario in g), (scenario,))


def group_value(by_arm: dict, group: tuple[str, ...], default=float("nan")):
    """The value of the first arm of ``group`` present in ``by_arm`` (a config runs one)."""
    return next((by_arm[a] for a in group if a in by_arm), default)


def bucket_a(records, cfg: str, ref: str, *, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED) -> dict:
    """SPEC §6.4 Bucket A at the nominal point: per arm, the bootstrap 95 % CI of the config's
    seed-mean IAE lies wholly below the reference's point value with its upper bound at most
    0.85 × the reference; Bucket A needs that in ≥ 4 of 5 arms. It needs a CI: with one seed
    no arm can pass."""
    ref_by = {
        arm_group(r["scenario"]): r["score"]
        for r in records
        if r["config"] == ref and r["submetric"] == "nominal"
    }
    mine = [r for r in records if r["config"] == cfg and r["submetric"] == "nominal"]
    per_arm, notes = {}, {}
    for sc in sorted({r["scenario"] for r in mine}):
        v = np.array([r["score"] for r in mine if r["scenario"] == sc])
        c1 = ref_by.get(arm_group(sc))
        if c1 is None or not np.all(np.isfinite(v)):
            per_arm[sc], notes[sc] = False, "failed or no reference"
            continue
        if len(v) < 2:
            per_arm[sc], notes[sc] = False, ONE_SEED
            continue
        hi = mean_ci(v, B=B, seed=seed)[1]  # NaN when every seed is the same: one seed's
        per_arm[sc] = bool(hi < c1 and hi <= 0.85 * c1)
        notes[sc] = f"upper {hi:.4g} vs reference {c1:.4g}"
    return {
        "reference": ref,
        "arms": per_arm,
        "notes": notes,
        "passes": sum(per_arm.values()),
        "bucket_a": sum(per_arm.values()) >= 4,
    }


def bucket_c(
    records, *, gated: str, ungated: str, ref: str, B=BOOTSTRAP_B, seed=BOOTSTRAP_SEED
) -> dict:
    """SPEC §6.4 Bucket C, measured: the ungated supervisor within 20 % of the reference on
    the nominal aggregate (the sum over arms of each arm's seed mean); the gate's intercept
    and detection rates against the shadow label above 0.7, with the lower bounds of their
    bootstrap CIs over grid positions (the report's, :func:`~benchmarks.gate_stats.rate_cis`:
    none below 10 positions) above 0.7; and ≥ 3 false negatives — admitted proposals the
    shadow label calls unsafe. Without a shadow label it cannot pass."""

    def agg(cfg):
        m = _Matrix(records, cfg, "nominal")
        return float(np.sum(m.arm_means())) if m.ops else float("nan")

    a_ref = agg(ref)
    within = bool(abs(agg(ungated) / a_ref - 1) <= 0.2) if a_ref else False
    cells = [r for r in records if r["config"] == gated and r.get("gate")]
    acc = gate_accounting([d for r in cells for d in r["gate"]])
    cis = rate_cis(cells, B=min(B, CLUSTER_B), seed=seed)
    lows = {
        k: None if cis[f"{k}_ci"] is None else cis[f"{k}_ci"][0] for k in ("intercept", "detection")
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
    moderate, from a CI); ambiguous when one is ambiguous; n/a without a CI or a finished
    reference; else does not clear."""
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
    point = [r for r in ratios.values() if "(point only)" in r["band"]]
    if point:
        one_seed = all(r.get("ci_note") == ONE_SEED for r in point)
        return "n/a (no CI: 1 seed)" if one_seed else "n/a (no CI)"
    if NO_REFERENCE in bands.values():
        return NO_REFERENCE
    return "does_not_clear"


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


def pairwise_d(records, twins: dict[str, str]) -> dict:
    """Cohen's d of each gated config against its ungated twin (``{gated: twin}``) per
    sub-metric and OP, as the paper's per-OP d: over that OP's cells (arms and seeds,
    distribution-level), ``{"d", "n": [gated, twin], "failed": [gated, twin]}``. d is NaN
    where either side failed a cell: dropping one side's failures would make failing look
    like an improvement."""
    by = _by(records, "config", "submetric", "F", "zF")
    out = {}
    for a, b in twins.items():
        for _, sm, F, zF in sorted(k for k in by if k[0] == a):
            va = [r["score"] for r in by[(a, sm, F, zF)]]
            vb = [r["score"] for r in by.get((b, sm, F, zF), [])]
            if not vb:
                continue
            failed = [sum(not math.isfinite(v) for v in side) for side in (va, vb)]
            d = cohens_d(va, vb) if not any(failed) else float("nan")
            out[f"{a} vs {b} | {sm} | ({F:g}, {zF:g})"] = {
                "d": d,
                "n": [len(va), len(vb)],
                "failed": failed,
            }
    return out
