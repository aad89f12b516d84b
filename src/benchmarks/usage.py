"""What a configuration costs to run: the wall clock of its supervisory cycles and the bill
and pace of its LLM calls."""

from __future__ import annotations

import numpy as np

__all__ = ["llm_usage", "percentiles", "supervisory_cycles", "wallclock"]


def wallclock(records) -> dict:
    """The supervisory cycles' wall clock (s) over ``records``: count, mean, P50/P95/P99, max,
    and whether the P95 fits a 60-s decision budget."""
    w = np.array([x for r in records for x in r.get("cycle_wall_s", [])])
    if w.size == 0:
        return {}
    out = percentiles(w)
    return out | {
        "mean": float(w.mean()),
        "p99": float(np.percentile(w, 99)),
        "deployable_p95_le_60s": out["p95"] <= 60,
    }


def percentiles(v) -> dict:
    """Count, P50, P95 and max of ``v`` ({} when empty)."""
    v = np.asarray(v, float)
    if v.size == 0:
        return {}
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def supervisory_cycles(rows: list[dict]) -> list[dict]:
    """A cell's LLM log as supervisory cycles: the gate's feedback revisions of a cycle are
    logged as rows of their own under its ``cycle``, and summed into it here (tokens, LLM
    seconds), so that a cycle's cost is held against the 5-min period whole."""
    by: dict = {}
    for i, c in enumerate(rows):
        k = c.get("cycle", ("row", i))
        t = by.setdefault(k, {"prompt_tokens": 0, "completion_tokens": 0, "latency_s": 0.0})
        for f in t:
            t[f] += c[f]
    return list(by.values())


def llm_usage(records, *, period_s: float = 300.0) -> dict:
    """An LLM config's bill and pace: tokens per supervisory cycle (its revisions in it), LLM
    seconds per cycle against the 5-min process period, requests, retries and the seconds
    they waited, and cost where the endpoint has prices (``None`` otherwise: no price is
    made up)."""
    rs = [r for r in records if "prompt_tokens" in r]
    if not rs:
        return {}
    cycles = [c for r in rs for c in supervisory_cycles(r.get("llm_cycles", []))]
    priced = [r["cost_usd"] for r in rs if r.get("cost_usd") is not None]
    lat = [c["latency_s"] for c in cycles]
    return {
        "cells": len(rs),
        "cycles": len(cycles),
        # SPEC §8.5: an escalation (the last accepted target re-emitted) is counted, as a
        # gate block is; a cycle's own row (revision 0), not the gate's revisions
        "escalated_cycles": sum(
            bool(c.get("escalated")) and not c.get("revision") and c.get("target") is not None
            for r in rs
            for c in r.get("llm_cycles", [])
        ),
        "endpoint": sorted({r.get("llm", "") for r in rs}),
        "models": sorted({(r.get("model") or {}).get("model", "") for r in rs}),
        "prompt_tokens": int(sum(r["prompt_tokens"] for r in rs)),
        "completion_tokens": int(sum(r["completion_tokens"] for r in rs)),
        "tokens_per_cycle": percentiles(
            [c["prompt_tokens"] + c["completion_tokens"] for c in cycles]
        ),
        "completion_tokens_per_cycle": percentiles([c["completion_tokens"] for c in cycles]),
        "llm_s_per_cycle": percentiles(lat),
        "llm_p95_fraction_of_period": (float(np.percentile(lat, 95)) / period_s) if lat else None,
        "requests": int(sum(r.get("llm_requests") or 0 for r in rs)),
        "retries": int(sum(r.get("llm_retries") or 0 for r in rs)),
        "retry_wait_s": float(sum(r.get("llm_wait_s") or 0.0 for r in rs)),
        "queue_wait_s": float(sum(r.get("llm_queue_s") or 0.0 for r in rs)),
        "cost_usd_total": float(sum(priced)) if priced else None,
        "cost_usd_per_cell": float(np.mean(priced)) if priced else None,
        "cells_priced": len(priced),
    }
