"""Sampling calibration: the paper's selection rule over a ``doe`` sweep (SPEC §8.7).

Each *setting* (one configuration under one ``T=…_p=…_R=…``) ran the nominal baseline on
several seeds. Among the settings whose bootstrap-CI upper bound of the canonical IAE is below
0.01, whose supervisory-cycle wall clock P95 is below 60 s and whose completion tokens per
cycle P95 are below 1000, the lowest mean IAE wins (ties: lower wall-clock P95, then the
setting's id). If none passes, the lowest mean IAE wins and ``fallback`` is recorded.
The bootstrap has the reference analyzer's settings (percentile, B = 1000, RNG seed
20260601, over seeds), drawn by scipy's ``bootstrap`` with numpy's generator, not the
analyzer's ``random.Random`` order statistics: within a few 1e-5 of the threshold the two can
part. A setting with fewer than two distinct seeds has no CI and cannot pass.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .bootstrap import mean_ci
from .names import ConfigName, UnknownConfigError
from .usage import percentiles, wallclock

__all__ = [
    "DOE_B",
    "DOE_RNG_SEED",
    "Rule",
    "Selection",
    "Setting",
    "doe_settings",
    "endpoint_entry",
    "select_sampling",
]

DOE_B = 1000
DOE_RNG_SEED = 20260601


@dataclass(frozen=True, kw_only=True)
class Rule:
    """The filter of the selection rule."""

    iae_ci_upper: float = 0.01
    wall_p95_s: float = 60.0
    completion_tokens_p95: float = 1000.0


@dataclass(frozen=True, kw_only=True)
class Setting:
    """One sampling setting of a DoE sweep, over its seeds."""

    id: str
    config: str
    sampling: str
    seeds: int
    last_seed: int
    failed: int
    mean_iae: float
    ci_upper: float | None
    wall_p95_s: float
    completion_tokens_p95: float
    passes: bool


@dataclass(frozen=True, kw_only=True)
class Selection:
    """What :func:`select_sampling` chose: the setting, whether no setting passed the rule
    (``fallback``), the rule and every setting's summary."""

    chosen: Setting
    fallback: bool
    rule: Rule
    settings: list[Setting]

    def to_dict(self) -> dict:
        return {
            "chosen": asdict(self.chosen),
            "fallback": self.fallback,
            "rule": asdict(self.rule),
            "bootstrap": {"method": "percentile", "B": DOE_B, "rng_seed": DOE_RNG_SEED},
            "settings": [asdict(s) for s in self.settings],
        }


def _ci_upper(v: np.ndarray) -> float | None:
    if len(v) < 2 or not np.all(np.isfinite(v)):
        return None
    hi = mean_ci(v, B=DOE_B, seed=DOE_RNG_SEED)[1]
    # identical seeds (greedy decoding): a zero-width CI, the mean
    return float(v.mean()) if math.isnan(hi) else hi


def doe_settings(records: list[dict], *, rule: Rule | None = None) -> list[Setting]:
    """Every setting of the sweep (configurations named ``NAME~T=…_p=…_R=…``)."""
    rule = rule or Rule()
    by: dict[str, list[dict]] = {}
    keys: dict[str, ConfigName] = {}
    for r in records:
        key = keys.get(r["config"]) or keys.setdefault(r["config"], _key(r["config"]))
        if key is not None and key.sampling is not None:
            by.setdefault(r["config"], []).append(r)
    return [_setting(name, rs, key=keys[name], rule=rule) for name, rs in sorted(by.items())]


def _key(name: str) -> ConfigName | None:
    try:
        return ConfigName.parse(name)
    except UnknownConfigError:  # a record of a name this version does not know
        return None


def _setting(name: str, rs: list[dict], *, key: ConfigName, rule: Rule) -> Setting:
    iae = np.array([r["iae"] for r in rs], float)
    seeds = sorted({r["seed"] for r in rs})
    failed = sum(r["status"] != "done" or not math.isfinite(r["iae"]) for r in rs)  # NaN too
    mean = float(iae.mean()) if failed == 0 else float("inf")
    up = _ci_upper(iae) if failed == 0 and len(seeds) >= 2 else None  # a seed twice is one
    toks = [c["completion_tokens"] for r in rs for c in r.get("llm_cycles", [])]
    # the report's percentiles; none measured: +inf, and the rule fails
    wall = wallclock(rs).get("p95", math.inf)
    tok = percentiles(toks).get("p95", math.inf)
    ok = (
        up is not None
        and up < rule.iae_ci_upper
        and wall < rule.wall_p95_s
        and tok < rule.completion_tokens_p95
    )
    return Setting(
        id=name,
        config=replace(key, sampling=None, endpoint=None).format(),
        sampling=key.sampling.label,
        seeds=len(seeds),
        last_seed=max(seeds),
        failed=failed,
        mean_iae=mean,
        ci_upper=up,
        wall_p95_s=wall,
        completion_tokens_p95=tok,
        passes=bool(ok),
    )


def select_sampling(records: list[dict], *, rule: Rule | None = None) -> Selection:
    """The paper's rule over a DoE sweep's records (see the module docstring)."""
    rule = rule or Rule()
    settings = doe_settings(records, rule=rule)
    if not settings:
        raise ValueError("no DoE settings in these records (configurations NAME~T=…_p=…_R=…)")
    passing = [s for s in settings if s.passes]
    pool = passing or settings
    best = min(pool, key=lambda s: (s.mean_iae, s.wall_p95_s, s.id))
    return Selection(chosen=best, fallback=not passing, rule=rule, settings=settings)


def endpoint_entry(name: str, endpoint: dict, selection: Selection) -> str:
    """An endpoints-file table that pins the chosen setting (``--llm NAME`` uses it)."""
    from supervisors.llm.families import Sampling

    smp = Sampling.parse(selection.chosen.sampling)
    lines = [
        f"# pinned by columna-bench doe-select: {selection.chosen.id}"
        + (" (fallback: no setting passed the rule)" if selection.fallback else ""),
        f"[{name}]",
        f"base_url = {json.dumps(endpoint['base_url'])}",
        f"model = {json.dumps(endpoint['model'])}",
    ]
    for key in ("family", "api_key_env", "max_concurrency", "requests_per_min"):
        if endpoint.get(key) is not None:
            lines.append(f"{key} = {json.dumps(endpoint[key])}")
    for key in ("price_prompt_per_1m", "price_completion_per_1m"):
        if endpoint.get(key) is not None:
            lines.append(f"{key} = {json.dumps(endpoint[key])}")
    lines += [f"temperature = {smp.temperature:g}", f"top_p = {smp.top_p:g}"]
    if smp.reasoning_budget is not None:
        lines.append(f"reasoning_budget = {smp.reasoning_budget}")
    return "\n".join(lines) + "\n"


def write_selection(root: str | Path, selection: Selection) -> Path:
    from .store import atomic_write, json_safe

    path = Path(root) / "doe_selection.json"
    atomic_write(path, json.dumps(json_safe(selection.to_dict()), indent=1).encode())
    return path
