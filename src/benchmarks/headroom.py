"""Headroom: every score normalized between the fixed spec over its backend (0) and the
oracle over that backend (100).

Per cell (OP, arm, sub-metric) of a backend and protocol: ``headroom = IAE(spec) −
IAE(oracle)``; a configuration's ``captured = (IAE(spec) − IAE(config)) / headroom`` and its
normalized score ``100 × captured`` (negative: worse than the spec; above 100: it beat the
oracle, a flaw of the search, listed by :func:`oracle_beaten`). The IAE is the record's
``iae``: against the operator's target, what the oracle minimizes (the baseline protocol's
``score`` is the IAE against the applied setpoints, which a supervisor could game).

A configuration's capture over many cells is the pooled ratio Σ(spec − config) / Σ headroom
over the cells with headroom, so that small cells never dominate it; its CI is a percentile
bootstrap over grid positions (OPs) and the configuration's seeds. Cells whose headroom is
(near-)zero, ``≤ max(HEADROOM_ABS, HEADROOM_REL × IAE(spec))``, are named and left out of
every capture ratio, never divided by ~0. A failed cell is +∞ IAE: a configuration that
failed on a cell with headroom has capture −∞ (``captured``), and the figure over its
completed cells beside it (``captured_finite``).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from .bootstrap import BOOTSTRAP_SEED, CLUSTER_B
from .cells import condition_of
from .configs import ORACLE_BUDGET, Config, find_config, oracle_budget

__all__ = [
    "BEAT_REL",
    "HEADROOM_ABS",
    "HEADROOM_REL",
    "cell_iae",
    "headroom",
    "oracle_beaten",
    "sensitivity",
]

#: (near-)zero headroom: at most this (mole fraction·min) or this fraction of the spec's IAE
HEADROOM_ABS = 1e-6
HEADROOM_REL = 1e-3
#: a configuration beats the oracle when its IAE is lower by more than this fraction of the
#: oracle's (the simulator's rtol is 1e-8 per step; summed IAEs agree far inside 1e-6)
BEAT_REL = 1e-6

Key = tuple  # (F, zF, scenario, submetric)


def cell_iae(records, config: str) -> dict[Key, dict[int, float]]:
    """``{(F, zF, scenario, submetric): {seed: iae}}`` of a configuration (a failed cell is
    +∞); nominal cells left out (no headline there)."""
    out: dict[Key, dict[int, float]] = defaultdict(dict)
    for r in records:
        if r["config"] != config or r["submetric"] == "nominal":
            continue
        v = float(r["iae"]) if r["status"] == "done" else math.inf
        out[(r["F"], r["zF"], r["scenario"], r["submetric"])][r["seed"]] = v
    return dict(out)


def _mean(seeds: dict[int, float]) -> float:
    return float(np.mean(list(seeds.values())))


def _oracles(cfgs: dict[str, Config | None]) -> dict[str, tuple[str, bool, bool]]:
    """``{oracle: (its spec, safe, default budget)}`` for each oracle of the records whose
    spec ran: the default-budget unconstrained one of each backend is the 100 (``primary``);
    the others of another budget are its variants."""
    out = {}
    for name, cfg in cfgs.items():
        if cfg is None or cfg.role != "oracle":
            continue
        ref = next(iter(cfg.same_backend().values()))
        if ref in cfgs:
            kind, budget = oracle_budget(cfg.supervisor)
            out[name] = (ref, kind == "oracle_safe", budget == ORACLE_BUDGET)
    return out


def headroom(records, *, B: int = CLUSTER_B) -> dict:
    """The report's Headroom section as data (see the module docstring): one entry per
    oracle that is the 100 of its backend, and the oracle's checks."""
    records = [r for r in records if condition_of(r) == "exact"]
    names = sorted({r["config"] for r in records})
    cfgs = {n: find_config(n) for n in names}
    oracles = _oracles(cfgs)
    out: dict = {"backends": {}, "beaten": [], "checked": {}, "method": _method(B)}
    primary = {}
    for o, (ref, safe, default) in sorted(oracles.items()):
        if not safe and (ref not in primary or default):
            primary[ref] = o
    for ref, o in sorted(primary.items()):
        out["backends"][cfgs[o].backend_label] = _backend(records, o, ref, cfgs, B=B)
    out["sensitivity"] = sensitivity(records, oracles)
    for o, (_, safe, default) in sorted(oracles.items()):
        if not default and o not in primary.values():
            continue  # a variant: measured against the oracle (the 100), not checked as one
        check = oracle_beaten(records, o, cfgs, gated_only=safe)
        out["beaten"] += check["beaten"]
        out["checked"][o] = check["checked"]
    out["beaten_by_oracles"] = _by_oracles(out, set(oracles))
    return out


def _by_oracles(out: dict, oracles: set[str]) -> list[dict]:
    """Per oracle and each other oracle checked against it (the safe one, budget variants):
    the cells compared, those where the other is lower, and by how much at most (the report
    lists the beats of every other configuration cell by cell)."""
    rows = []
    for o, checked in sorted(out["checked"].items()):
        for c, n in sorted(checked.items()):
            if c not in oracles:
                continue
            by = [r["by"] for r in out["beaten"] if r["oracle"] == o and r["config"] == c]
            rows.append(
                {
                    "oracle": o,
                    "config": c,
                    "cells": n,
                    "beaten": len(by),
                    "max_by": max(by, default=0.0),
                }
            )
    return rows


def sensitivity(records, oracles: dict) -> list[dict]:
    """Each budget variant of an oracle (same spec, not safe, not the default) against the
    default one of its backend: the headline P95 (per-OP P95 over arms of the IAE, P95 over
    OPs) per sub-metric and its relative change, on the cells both ran."""
    from .paper_stats import headline_p95

    base = {ref: o for o, (ref, safe, default) in oracles.items() if default and not safe}
    out = []
    for o, (ref, safe, _) in sorted(oracles.items()):
        if safe or ref not in base or o == base[ref]:
            continue
        mine = {k for k in cell_iae(records, o)}
        for sm in sorted({k[3] for k in mine}):
            both = [
                {**r, "score": r["iae"] if r["status"] == "done" else math.inf}
                for r in records
                if r["config"] in (o, base[ref])
                and (r["F"], r["zF"], r["scenario"], r["submetric"]) in mine
            ]
            p0 = headline_p95(both, base[ref], sm)["p95_failure_aware"]
            p1 = headline_p95(both, o, sm)["p95_failure_aware"]
            rel = (p1 - p0) / p0 if p0 else math.nan
            cells = sum(k[3] == sm for k in mine)
            row = {"oracle": base[ref], "variant": o, "submetric": sm, "cells": cells}
            out.append(row | {"p95": p0, "p95_variant": p1, "change": rel})
    return out


def _method(B: int) -> str:
    return (
        f"pooled Σ(spec − config) / Σ headroom over the cells with headroom; 95 % percentile "
        f"bootstrap over OPs and seeds, B = {B}; (near-)zero headroom: ≤ max({HEADROOM_ABS:g}, "
        f"{HEADROOM_REL:g} × IAE(spec))"
    )


def _backend(records, oracle: str, ref: str, cfgs: dict, *, B: int) -> dict:
    spec, orc = cell_iae(records, ref), cell_iae(records, oracle)
    cells, none = {}, []
    unpaired = [  # a cell one side never ran: no headroom measured there
        {"cell": _label(k), "why": f"{'the oracle' if k in spec else 'the spec'} did not run it"}
        for k in sorted(set(spec) ^ set(orc))
    ]
    for k in sorted(set(spec) & set(orc)):
        s, o = _mean(spec[k]), _mean(orc[k])
        if not (math.isfinite(s) and math.isfinite(o)):
            unpaired.append({"cell": _label(k), "why": "the spec or the oracle failed"})
            continue
        h = s - o
        cells[k] = {"spec": s, "oracle": o, "headroom": h, "relative": h / s if s else 0.0}
        if h <= max(HEADROOM_ABS, HEADROOM_REL * s):
            none.append(_label(k))
    protocol = cfgs[ref].protocol
    configs, other = {}, {}
    for c, cfg in cfgs.items():
        if c in (oracle, ref) or cfg is None or cfg.backend_label != cfgs[ref].backend_label:
            continue
        if cfg.protocol != protocol:
            other[c] = f"protocol {cfg.protocol} ≠ {ref}'s {protocol}: its cells do not pair"
            continue
        configs[c] = capture(cells, cell_iae(records, c), none=set(none), B=B)
    return {
        "oracle": oracle,
        "spec": ref,
        "protocol": protocol,
        "cells": {_label(k): v for k, v in cells.items()},
        "no_headroom": none,
        "unpaired": unpaired,
        "maps": _maps(cells, none, configs_iae={c: cell_iae(records, c) for c in configs}),
        "summary": _by_submetric(cells, none),
        "configs": configs,
        "not_comparable": other,
    }


def _label(k: Key) -> str:
    F, zF, sc, sm = k
    return f"F={F:g} zF={zF:g} {sc} {sm}"


def _by_submetric(cells: dict, none: list[str]) -> dict:
    """Per sub-metric: cells with headroom / all, Σ headroom and Σ headroom / Σ spec IAE
    over the cells with headroom (the captures' denominator: a cell where the spec beats
    the oracle is listed as beaten, not summed in as negative headroom)."""
    out = {}
    for sm in sorted({k[3] for k in cells}):
        mine = {k: v for k, v in cells.items() if k[3] == sm}
        used = [v for k, v in mine.items() if _label(k) not in none]
        h = sum(v["headroom"] for v in used)
        s = sum(v["spec"] for v in used)
        out[sm] = {
            "cells": len(mine),
            "with_headroom": sum(_label(k) not in none for k in mine),
            "headroom": h,
            "relative": h / s if s else 0.0,
        }
    return out


def capture(cells: dict, conf: dict, *, none: set[str], B: int) -> dict:
    """A configuration's pooled capture per sub-metric with its bootstrap CI (module
    docstring); ``conf`` is its :func:`cell_iae`."""
    out = {}
    for sm in sorted({k[3] for k in cells}):
        keys = [k for k in cells if k[3] == sm and k in conf]
        use = [k for k in keys if _label(k) not in none]
        row: dict = {
            "cells": len(keys),
            "used": len(use),
            "excluded_no_headroom": len(keys) - len(use),
            # cells of the pairing this config never ran: its capture is over fewer cells
            # than its neighbours' (ranked side by side, they would not compare like with like)
            "missing": sum(k[3] == sm and k not in conf and _label(k) not in none for k in cells),
        }
        if not use:
            row.update(captured=None, score=None, ci=None, note="no headroom")
            out[sm] = row
            continue
        cap, fin, failed = _pooled(cells, conf, use)
        ci = _bootstrap(cells, conf, use, B=B)
        row.update(
            captured=cap,
            score=100 * cap,
            captured_finite=fin,
            failed_cells=failed,
            ci=ci,
            score_ci=None if ci is None else [100 * ci[0], 100 * ci[1]],
            seeds=len({s for k in use for s in conf[k]}),
            note=_capture_note(ci, row["missing"]),
        )
        out[sm] = row
    return out


def _capture_note(ci, missing: int) -> str:
    notes = [] if ci is not None else ["n/a (one resample unit)"]
    if missing:
        notes.append(f"{missing} paired cells not run: over fewer cells than the others'")
    return "; ".join(notes)


def _pooled(cells: dict, conf: dict, use: list, idx=None) -> tuple[float, float, int]:
    """(capture, capture over the finite cells, failed cells); ``idx`` picks seeds."""
    gain = hs = gain_f = hs_f = 0.0
    failed = 0
    for k in use:
        vals = list(conf[k].values()) if idx is None else [conf[k][s] for s in idx(conf[k])]
        c = float(np.mean(vals))
        s, h = cells[k]["spec"], cells[k]["headroom"]
        gain, hs = gain + (s - c), hs + h
        if math.isfinite(c):
            gain_f, hs_f = gain_f + (s - c), hs_f + h
        else:
            failed += 1
    return gain / hs, (gain_f / hs_f if hs_f else math.nan), failed


def _bootstrap(cells: dict, conf: dict, use: list, *, B: int) -> list[float] | None:
    """Percentile CI of the pooled capture, OPs and seeds resampled together."""
    ops = sorted({k[:2] for k in use})
    seeds = sorted({s for k in use for s in conf[k]})
    if len(ops) * len(seeds) < 2:
        return None
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    by_op = defaultdict(list)
    for k in use:
        by_op[k[:2]].append(k)
    vals = []
    for _ in range(B):
        pick = rng.integers(0, len(ops), len(ops))
        draw = [seeds[i] for i in rng.integers(0, len(seeds), len(seeds))]
        keys = [k for i in pick for k in by_op[ops[i]]]

        def idx(d, draw=draw):
            return [s for s in draw if s in d] or list(d)

        vals.append(_pooled(cells, conf, keys, idx)[0])
    v = np.where(np.isnan(vals), -np.inf, vals)  # a resample of only failed cells
    # no interpolation between order statistics: −∞ (failed cells) stays a value
    lo, hi = np.percentile(v, [2.5, 97.5], method="inverted_cdf")
    return [float(lo), float(hi)]


def _maps(cells: dict, none: list[str], *, configs_iae: dict) -> dict:
    """Per sub-metric, per OP ``"F/zF"``: the headroom Σh and Σh/Σspec over the arms, and
    each configuration's pooled capture over the arms with headroom (None: none there)."""
    out: dict = {}
    for sm in sorted({k[3] for k in cells}):
        ops = sorted({k[:2] for k in cells if k[3] == sm})
        rel, absolute, caps = {}, {}, {c: {} for c in configs_iae}
        for op in ops:
            mine = [k for k in cells if k[3] == sm and k[:2] == op]
            s = sum(cells[k]["spec"] for k in mine)
            absolute[f"{op[0]:g}/{op[1]:g}"] = h = sum(cells[k]["headroom"] for k in mine)
            rel[f"{op[0]:g}/{op[1]:g}"] = h / s if s else 0.0
            use = [k for k in mine if _label(k) not in none]
            for c, conf in configs_iae.items():
                u = [k for k in use if k in conf]
                caps[c][f"{op[0]:g}/{op[1]:g}"] = _pooled(cells, conf, u)[0] if u else None
        out[sm] = {"headroom": absolute, "relative_headroom": rel, "captured": caps}
    return out


def oracle_beaten(records, oracle: str, cfgs: dict, *, gated_only: bool) -> dict:
    """Every cell where a configuration of the oracle's backend and protocol has an IAE
    lower than the oracle's by more than ``BEAT_REL`` of it (a flaw of the search); for the
    safe oracle only the gated configurations count (an ungated one may violate); the other
    oracles (the safe one, budget variants) count against the unconstrained one.
    Returns ``{"beaten": [...], "checked": {config: cells compared}}``."""
    ocfg = cfgs[oracle]
    orc = cell_iae(records, oracle)
    out, checked = [], {}
    for c, cfg in sorted(cfgs.items()):
        if c == oracle or cfg is None or cfg.backend_label != ocfg.backend_label:
            continue
        if cfg.protocol != ocfg.protocol or (gated_only and cfg.gate is None):
            continue
        for k, seeds in sorted(cell_iae(records, c).items()):
            if k not in orc:
                continue
            checked[c] = checked.get(c, 0) + len(seeds)
            o = _mean(orc[k])
            for seed, v in sorted(seeds.items()):
                # a cell the oracle failed and the config finished: beaten outright
                if (math.isfinite(v) and not math.isfinite(o)) or v < o - BEAT_REL * abs(o):
                    out.append(
                        {
                            "oracle": oracle,
                            "config": c,
                            "seed": seed,
                            "cell": _label(k),
                            "iae": v,
                            "oracle_iae": o,
                            "by": (o - v) / o if o and math.isfinite(o) else math.inf,
                        }
                    )
    return {"beaten": out, "checked": checked}
