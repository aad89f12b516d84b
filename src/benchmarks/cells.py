"""Cells and suites. A cell is (config, operating point, arm, sub-metric, seed); its id is
stable and readable. Cells run in *groups* — the five arms of one (config, OP, sub-metric,
seed) in canonical order on one env — so that a reused controller carries its memory from
arm to arm exactly as the reference's baselines did."""

from __future__ import annotations

import math
import re
from dataclasses import KW_ONLY, dataclass, replace

from columna_gym.conditions import ANALYZER, CONDITIONS, UnknownConditionError, condition_kwargs
from columna_gym.operating_points import GRID_F, GRID_ZF, grid_points
from columna_gym.scenarios import AGENT_ARMS, BASELINE_ARMS
from columna_gym.spec import NOMINAL_OP, STEP_MIN, is_nominal, is_whole_steps
from columna_gym.validation import is_count
from supervisors.llm.families import Sampling

from .configs import ARCHETYPE_NAMES, Config, get_config

__all__ = [
    "ANALYZER",
    "CONDITIONS",
    "DOE_SEEDS",
    "GATE_STRESS_CONFIGS",
    "SUITES",
    "SUITE_CONFIGS",
    "Cell",
    "Group",
    "SweepSettingsError",
    "UnknownConditionError",
    "UnknownSuiteError",
    "arms_for",
    "condition_kwargs",
    "condition_of",
    "default_seeds",
    "doe_grid",
    "group_id_of",
    "is_doe",
    "paired_order",
    "suite_groups",
]


class UnknownSuiteError(ValueError):
    """A suite name that does not exist; the message lists the valid ones."""


class SweepSettingsError(ValueError):
    """Seeds, a horizon or a plan a sweep cannot run (checked before anything runs)."""


def condition_of(rec: dict) -> str:
    """A record's measurement/plant condition (records of earlier sweeps: the exact column)."""
    return rec.get("condition", "exact")


def group_id_of(rec: dict) -> str:
    """The id of the group a record belongs to (:attr:`Group.id`, where its trajectory is
    stored)."""
    op, cond = (rec["F"], rec["zF"]), condition_of(rec)
    return Group(rec["config"], op, rec["submetric"], rec["seed"], (), condition=cond).id


def arms_for(config: Config) -> tuple[str, ...]:
    return BASELINE_ARMS if config.protocol == "baseline" else AGENT_ARMS


def _cond_suffix(condition: str) -> str:
    return "" if condition == "exact" else f"__cond={condition}"


@dataclass(frozen=True)
class Cell:
    """One episode of a sweep: a configuration at an operating point under one scenario arm,
    sub-metric, seed and condition; :attr:`id` is its key in the store."""

    config: str
    op: tuple[float, float]
    scenario: str
    submetric: str
    seed: int
    _: KW_ONLY
    condition: str = "exact"

    @property
    def id(self) -> str:
        """The cell's id, e.g. ``C1_x1__F=1_zF=0.5__F_step_+20pct__nominal__seed0``."""
        return (
            f"{self.config}__F={self.op[0]:g}_zF={self.op[1]:g}__{self.scenario}__"
            f"{self.submetric}__seed{self.seed}{_cond_suffix(self.condition)}"
        )


@dataclass(frozen=True)
class Group:
    """The cells a worker runs together: one configuration, operating point, sub-metric, seed
    and condition over the suite's scenario arms (one supervisor session)."""

    config: str
    op: tuple[float, float]
    submetric: str
    seed: int
    scenarios: tuple[str, ...]
    _: KW_ONLY
    horizon_min: float | None = None  # an override of the protocol's horizon (smoke runs)
    condition: str = "exact"

    @property
    def id(self) -> str:
        """The group's id (its file in the store)."""
        return (
            f"{self.config}__F={self.op[0]:g}_zF={self.op[1]:g}__{self.submetric}__seed{self.seed}"
            f"{_cond_suffix(self.condition)}"
        )

    def cells(self) -> list[Cell]:
        """The group's cells, one per scenario arm."""
        return [
            Cell(self.config, self.op, s, self.submetric, self.seed, condition=self.condition)
            for s in self.scenarios
        ]


_SUBS = ("target_acquisition", "disturbance_rejection")
#: suite name → (operating points, sub-metrics); ``columna-bench run SUITE`` (``doe`` and
#: ``custom:F/zF:SUBMETRIC`` are parsed by :func:`suite_groups`)
SUITES: dict[str, tuple[list[tuple[float, float]], tuple[str, ...]]] = {
    "nominal": ([NOMINAL_OP], ("nominal",)),
    "headline16": (grid_points(include_nominal=False), _SUBS),
    "screening": (
        [(F, z) for F in (GRID_F[0], GRID_F[-1]) for z in (GRID_ZF[0], GRID_ZF[-1])],
        _SUBS,
    ),
    "pareto": ([NOMINAL_OP, (0.8, 0.45)], ("nominal", "target_acquisition")),
    "gate_pass": ([NOMINAL_OP, (1.2, 0.55), (1.2, 0.45), (0.8, 0.55)], ("nominal", *_SUBS)),
    "robust16": (grid_points(include_nominal=False), _SUBS),
    "gate_stress": (grid_points(include_nominal=False), _SUBS),
}
#: the archetypes bare and behind each filter: the gate_stress suite's configurations
GATE_STRESS_CONFIGS = tuple(
    f"A_{a}{f}" for a in ARCHETYPE_NAMES for f in ("", "+gate", "+lsf", "+clamp")
)
#: configurations a suite runs when none are named
SUITE_CONFIGS: dict[str, tuple[str, ...]] = {"gate_stress": GATE_STRESS_CONFIGS}
#: suites that run every condition (the others run the paper's exact column)
SUITE_CONDITIONS: dict[str, tuple[str, ...]] = {"robust16": CONDITIONS}


#: the paper's sampling design of experiments (SPEC §8.7): T × top_p × reasoning on the
#: nominal baseline (an undisturbed hold at the nominal point), seeds 0–4: 45 × 5 = 225 runs
DOE_T = (0.0, 0.3, 0.6, 0.8, 1.0)
DOE_P = (0.8, 0.95, 1.0)
DOE_R = ("off", "on1024", "on4096")
DOE_SEEDS = 5
DOE_SCENARIO = "hold"


def doe_grid(spec: str = "doe") -> list[Sampling]:
    """The settings of ``doe`` or of a reduced ``doe:T=0,0.6_p=0.95,1_R=off`` (the factors
    spelled as in a configuration's ``~T=…_p=…_R=…``; the ``:`` between factors of earlier
    versions is read the same way)."""
    factors = {"T": DOE_T, "p": DOE_P, "R": DOE_R}
    if spec != "doe":
        head, _, body = spec.partition(":")
        if head != "doe" or not body:
            raise UnknownSuiteError(f"doe suite {spec!r}: use doe or doe:T=.._p=.._R=..")
        try:
            for part in re.split("[_:]", body):
                key, vals = part.split("=", 1)
                if key not in factors:
                    raise ValueError(f"unknown factor {key!r}")
                factors[key] = tuple(vals.split(","))
        except ValueError as exc:
            raise UnknownSuiteError(
                f"doe suite {spec!r}: factors are T=.._p=.._R=off|on<budget> ({exc})"
            ) from None
    T, P, R = factors["T"], factors["p"], factors["R"]
    try:
        return [Sampling.parse(f"T={t}_p={p}_R={r}") for t in T for p in P for r in R]
    except ValueError as exc:
        raise UnknownSuiteError(f"doe suite {spec!r}: {exc}") from None


def is_doe(suite: str) -> bool:
    return suite == "doe" or suite.startswith("doe:")


#: suites whose statistics need several seeds by design
SUITE_SEEDS = {"robust16": 3, "gate_stress": 3}


def default_seeds(suite: str) -> int:
    """Seeds a suite runs when none are asked for (the DoE's five, robust16's and
    gate_stress's three, else one)."""
    return DOE_SEEDS if is_doe(suite) else SUITE_SEEDS.get(suite, 1)


def _doe_groups(suite, configs, seeds, *, first_seed, horizon_min) -> list[Group]:
    grid = doe_grid(suite)
    out = []
    for name in configs:
        cfg = get_config(name)
        cfgs = [cfg]
        if cfg.uses_llm and cfg.sampling is None:
            cfgs = [get_config(replace(cfg.key, sampling=s)) for s in grid]
        for c in cfgs:
            for seed in range(first_seed, first_seed + (seeds if c.stochastic else 1)):
                g = Group(
                    c.name, NOMINAL_OP, "nominal", seed, (DOE_SCENARIO,), horizon_min=horizon_min
                )
                out.append(g)
    return out


def custom_suite(spec: str) -> tuple[list[tuple[float, float]], tuple[str, ...]]:
    """``custom:OPS[:SUBMETRICS]``, e.g. ``custom:1.2/0.55,0.8/0.45:target_acquisition``."""
    parts = spec.split(":")
    if len(parts) not in (2, 3) or parts[0] != "custom" or not parts[1]:
        raise UnknownSuiteError(f"custom suite {spec!r}: use custom:F/zF,F/zF[:submetric,...]")
    try:
        ops = [tuple(float(v) for v in op.split("/")) for op in parts[1].split(",")]
    except ValueError:
        raise UnknownSuiteError(f"custom suite {spec!r}: operating points are F/zF") from None
    if any(len(op) != 2 or not (0 < op[0] < math.inf and 0 < op[1] < 1) for op in ops):
        raise UnknownSuiteError(
            f"custom suite {spec!r}: operating points are F/zF with F > 0 and 0 < zF < 1"
        )
    subs = tuple(parts[2].split(",")) if len(parts) == 3 else ("nominal", *_SUBS)
    unknown = [sm for sm in subs if sm not in ("nominal", *_SUBS)]
    if unknown:
        raise UnknownSuiteError(
            f"custom suite {spec!r}: unknown sub-metric(s) {unknown}; valid: nominal, "
            f"{', '.join(_SUBS)}"
        )
    return ops, subs


def _check_plan(seeds, first_seed, horizon_min) -> None:
    if not (is_count(seeds) and seeds >= 1):  # numpy's integers too, not a bool
        raise SweepSettingsError(f"seeds={seeds!r}: an integer >= 1")
    if not (is_count(first_seed) and first_seed >= 0):
        raise SweepSettingsError(f"first_seed={first_seed!r}: an integer >= 0")
    if horizon_min is not None and not is_whole_steps(horizon_min):
        raise SweepSettingsError(
            f"horizon_min={horizon_min!r}: a positive multiple of {STEP_MIN:g} min"
        )


def _unique(groups: list[Group], suite: str) -> list[Group]:
    """The groups once each (a configuration named twice, or by two names of one, runs
    once); two groups of one id that differ (operating points that print alike) refused."""
    seen: dict[str, Group] = {}
    for g in groups:
        prev = seen.setdefault(g.id, g)
        if prev != g:
            raise SweepSettingsError(
                f"two groups share the id {g.id} ({prev.op} and {g.op}): give operating "
                "points that differ within 6 significant digits"
            )
    if not seen:
        raise SweepSettingsError(f"{suite!r} with these configurations has no group to run")
    return list(seen.values())


def suite_groups(
    suite: str,
    configs: list[str],
    seeds: int = 1,
    *,
    horizon_min: float | None = None,
    first_seed: int = 0,
    conditions: tuple[str, ...] | None = None,
) -> list[Group]:
    """All groups of a suite: configs × conditions × OPs × sub-metrics × seeds (deterministic
    configs run one seed on the exact column). ``conditions`` (default: the suite's, the exact
    column except for ``robust16``) are names of ``CONDITIONS``. At the nominal point only the
    'nominal' sub-metric applies, elsewhere only
    target acquisition and disturbance rejection. ``doe`` runs each LLM config under every
    sampling setting of the design on the nominal baseline."""
    _check_plan(seeds, first_seed, horizon_min)
    if is_doe(suite):
        groups = _doe_groups(suite, configs, seeds, first_seed=first_seed, horizon_min=horizon_min)
        return _unique(groups, suite)
    if suite.startswith("custom:"):
        ops, subs = custom_suite(suite)
    elif suite in SUITES:
        ops, subs = SUITES[suite]
    else:
        raise UnknownSuiteError(
            f"unknown suite {suite!r}; valid: {', '.join(SUITES)}, doe[:T=.._p=.._R=..] or "
            "custom:F/zF,...[:submetrics]"
        )
    out = []
    if conditions is None:
        conditions = SUITE_CONDITIONS.get(suite, ("exact",))
    for cond in conditions:
        condition_kwargs(cond, "pid")  # an unknown name lists the valid ones
    for name in configs:
        cfg = get_config(name)
        for cond in conditions:
            # a seed draws the noise and the plant: every seed runs off the exact column
            n_seeds = seeds if (cfg.stochastic or cond != "exact") else 1
            if (why := cfg.cannot_run(cond, range(first_seed, first_seed + n_seeds))) is not None:
                raise SweepSettingsError(why)
            for op in ops:
                nominal = is_nominal(op)
                for sm in subs:
                    if (sm == "nominal") != nominal:
                        continue
                    for seed in range(first_seed, first_seed + n_seeds):
                        kw = {"horizon_min": horizon_min, "condition": cond}
                        out.append(Group(cfg.name, op, sm, seed, arms_for(cfg), **kw))
    return _unique(out, suite)


def paired_order(groups: list[Group]) -> list[Group]:
    """The order a sweep runs its groups in: seed by seed, and within a seed one operating
    point and sub-metric at a time under every condition and configuration. A long sweep
    stopped early (and resumed later) has then run matched cells — the same cell under each
    condition and configuration — rather than one condition whole and the next not at all.
    The set of groups is unchanged; ties keep the suite's order."""

    def ranks(values) -> dict:
        out: dict = {}
        for v in values:
            out.setdefault(v, len(out))
        return out

    block = ranks((g.op, g.submetric) for g in groups)
    cond = ranks(g.condition for g in groups)
    config = ranks(g.config for g in groups)
    return sorted(
        groups,
        key=lambda g: (g.seed, block[g.op, g.submetric], cond[g.condition], config[g.config]),
    )
