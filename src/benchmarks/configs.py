"""Configurations of the ladder, as data: backend, supervisor, gate, protocol.

C0 and C1 are fixed-spec supervisors over the PI and ``paper_c1`` MPC backends (baseline
protocol: the setpoint arm is tracked). C2/C3 are the LLM over the ``paper_agent`` backend
(agent protocol: the setpoint arm is an undisturbed hold), C3 behind the gate. Since the paper's
C1 came from a per-OP-linearized MPC and its C2/C3 from another backend, ``C1_agent_backend``
runs the fixed spec over exactly the backend C2/C3 use.

The paper's LLM configurations show the Observer's single line (history 0, SPEC §8.3); the
``_h3`` variants show the last three cycles as well. With several endpoints an LLM config runs
once per endpoint as ``C2@name`` (the endpoint is then part of the cell id).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import json
from dataclasses import dataclass, field, replace
from typing import Any

from supervisors.llm.families import Sampling

from .names import USAGE, ConfigName, UnknownConfigError, lever_settings

__all__ = [
    "CONFIGS",
    "Config",
    "SupervisorImportError",
    "UnknownConfigError",
    "find_config",
    "get_config",
    "import_supervisor",
    "register_config",
    "registered",
]


#: the fields that label a configuration and change none of its records
_LABEL_FIELDS = ("name", "role", "same_backend_reference", "ungated_twin", "batchable")


def _default(f: dataclasses.Field):
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _canonical_value(obj):
    """A setting JSON cannot write, as a value that does not change between processes."""
    if isinstance(obj, set | frozenset):
        return sorted(obj, key=repr)
    if dataclasses.is_dataclass(obj):
        return {"type": type(obj).__qualname__, **dataclasses.asdict(obj)}
    if hasattr(obj, "__dict__"):
        return {"type": type(obj).__qualname__, **vars(obj)}
    return {"type": type(obj).__qualname__, "repr": repr(obj)}


@dataclass(frozen=True, kw_only=True)
class Config:
    """One configuration.

    Attributes:
        name: label (also in cell ids).
        backend: ``"pid"`` or ``"mpc"``; ``mpc``: preset name; ``mpc_multiplier``: r ×.
        supervisor: ``"fixed_spec"``, ``"llm"``, ``"hybrid"`` (the fixed spec, handing over to
            the LLM when the regime detector fires), ``"rl"``, ``"rl_unconstrained"``,
            ``"oracle"`` / ``"oracle_safe"`` (perfect foresight, :mod:`supervisors.oracle`)
            or ``"import:module:Class"`` (any Supervisor).
        gate: keyword arguments of the filter (:class:`gate.CounterfactualGate` by
            default), or ``None``.
        filter: which filter ``gate`` configures: ``"gate"`` (the counterfactual gate),
            ``"lsf"`` (the linear predictive safety filter) or ``"clamp"``
            (``gate.filters.FILTERS``).
        protocol: ``"baseline"`` (C0/C1 tables) or ``"agent"`` (the paper's C2/C3).
        stochastic: whether seeds matter (deterministic configs run seed 0 only).
        llm: options of the LLM supervisor (prompt, history).
        endpoint: the endpoint name of a ``config@name`` variant (``None``: the sweep's).
        role: ``"supervisor"`` (judged: ratios, outcome classes), ``"reference"`` (C1, the
            fixed spec over the agents' backend), ``"baseline"`` (C0) or ``"oracle"`` (the
            perfect-foresight search: the headroom's upper reference, never judged).
        same_backend_reference: the fixed spec over this config's own backend (the
            like-for-like reference; default by backend).
        ungated_twin: for a gated config, the same config without the gate.
        sampling: a sampling setting overriding the family's pin (``NAME~T=…_p=…_R=…``).
        batchable: its proposals depend only on (obs, info, seed) (no endpoint, no wall
            clock, no probing of the env), so its groups may share one vector env.
    """

    name: str
    backend: str
    supervisor: str
    protocol: str
    mpc: str = "paper_agent"
    mpc_multiplier: float | None = None
    gate: dict | None = None
    filter: str = "gate"
    stochastic: bool = False
    llm: dict = field(default_factory=dict)
    endpoint: str | None = None
    role: str = "supervisor"
    same_backend_reference: str | None = None
    ungated_twin: str | None = None
    sampling: Sampling | None = None
    batchable: bool = False

    @functools.cached_property
    def key(self) -> ConfigName:
        """The name's parts (:class:`~benchmarks.names.ConfigName`)."""
        return ConfigName.parse(self.name)

    @property
    def settings_digest(self) -> str:
        """12 hex digits of the settings: every field but the labels (``_LABEL_FIELDS``) that
        differs from its default, as canonical JSON (an object by its type and attributes,
        never its address; a field added later with a default leaves the digests as they
        were). A sweep's store records them, so a configuration whose settings changed under
        its name (a lever's value, a configuration registered again) does not resume a store
        of the old ones."""
        fields = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in _LABEL_FIELDS and getattr(self, f.name) != _default(f)
        }
        text = json.dumps(fields, sort_keys=True, default=_canonical_value)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @property
    def uses_llm(self) -> bool:
        """Whether the supervisor calls an LLM endpoint (the LLM configs and the hybrid)."""
        return self.supervisor in ("llm", "hybrid")

    @property
    def backend_label(self) -> str:
        """``pid`` or ``mpc:<preset>[×r]`` (what a ratio's two sides run on)."""
        if self.backend == "pid":
            return "pid"
        m = "" if self.mpc_multiplier is None else f"×{self.mpc_multiplier:g}"
        return f"mpc:{self.mpc}{m}"

    def paper_references(self) -> dict[str, str]:
        """The paper's comparators: C1 ×1 for target acquisition, C1 ×100 for disturbance
        rejection (SPEC §7)."""
        return dict(PAPER_REFERENCES)

    def same_backend(self) -> dict[str, str]:
        """The like-for-like comparator per sub-metric: the fixed spec over this backend."""
        ref = self.same_backend_reference or ("C0" if self.backend == "pid" else "C1_agent_backend")
        return {sm: ref for sm in PAPER_REFERENCES}

    @property
    def nominal_reference(self) -> str:
        """Bucket A's reference at the nominal point (the paper's C1 ×1)."""
        return PAPER_REFERENCES["target_acquisition"]

    def env_kwargs(self) -> dict[str, Any]:
        from columna_gym.regulatory import mpc_preset

        kw: dict[str, Any] = {"backend": self.backend, "protocol": self.protocol}
        if self.backend == "mpc":
            kw["mpc"] = mpc_preset(self.mpc, multiplier=self.mpc_multiplier)
        return kw

    def cannot_run(self, condition: str, seeds: range) -> str | None:
        """Why this configuration cannot run these seeds under ``condition``, or None.
        Config RL acts with the policy of the cell's training seed and has one per shipped
        seed; an oracle plans on forks that replay the analyzers' future noise, so off the
        exact column it would foresee what no causal supervisor can."""
        if self.supervisor.partition(":")[0] in ORACLES and condition != "exact":
            return (
                f"{self.name} plans on forks that replay the analyzers' future noise: it runs "
                "on the exact column only"
            )
        if self.supervisor == "rl":
            from supervisors.rl import SHIPPED_POLICIES

            if not set(seeds) <= set(SHIPPED_POLICIES):
                return (
                    f"{self.name} runs seeds {sorted(SHIPPED_POLICIES)} only (one policy per "
                    f"training seed); asked {seeds.start}..{seeds.stop - 1}"
                )
        return None

    def supervisor_factory(self, llm=None, *, owner: str = ""):
        """A fresh supervisor for one cell; ``llm`` is the sweep's
        :class:`~benchmarks.llm.LLMRuntime`, ``owner`` the group id (limiter, cassette)."""
        if self.supervisor == "fixed_spec":
            from supervisors import FixedSpec

            return FixedSpec()
        if self.uses_llm:
            from supervisors.llm import LLMSupervisor

            if llm is None:
                raise RuntimeError(f"config {self.name} needs an LLM endpoint")
            client = llm.client(self.endpoint, owner=owner, sampling=self.sampling)
            agent = LLMSupervisor(client=client, **self.llm)
            if self.supervisor == "hybrid":
                from supervisors.hybrid import HybridSupervisor

                return HybridSupervisor(expert=agent)
            return agent
        if self.supervisor == "rl":
            from supervisors.rl import SHIPPED_POLICIES, RLSupervisor

            return RLSupervisor(SHIPPED_POLICIES)  # the policy of the cell's training seed
        if self.supervisor == "rl_unconstrained":
            from supervisors.rl import SHIPPED_POLICY, RLSupervisor

            return RLSupervisor(SHIPPED_POLICY)
        if self.supervisor.startswith("archetype:"):
            from supervisors.archetypes import ARCHETYPES

            return ARCHETYPES[self.supervisor.split(":", 1)[1]]()
        if self.supervisor.partition(":")[0] in ORACLES:
            from supervisors.oracle import Oracle

            kind, budget = oracle_budget(self.supervisor)
            return Oracle(safe=kind == "oracle_safe", **budget)
        if self.supervisor.startswith("import:"):
            return import_supervisor(self.supervisor)()
        raise UnknownConfigError(f"unknown supervisor {self.supervisor!r}")


class SupervisorImportError(UnknownConfigError):
    """``import:module:Class`` that cannot be imported or is not a class."""


def import_supervisor(spec: str):
    """The class named by ``import:module:Class`` (modules resolve from the current
    directory, as ``python -m`` would)."""
    import os
    import sys

    _, module, cls = spec.split(":")
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        obj = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise SupervisorImportError(f"{spec}: {type(exc).__name__}: {exc}") from None
    if not callable(obj):
        raise SupervisorImportError(f"{spec}: {cls} is not a class")
    return obj


_PAPER_GATE: dict = {}
#: the archetype supervisors (supervisors/archetypes.py) as configurations ``A_<name>``
ARCHETYPE_NAMES = ("follower", "drift", "noisy", "random", "adversary")
#: the hybrid's gate: the lever that the campaign shows usable from off-spec starts (docs/gate.md)
HYBRID_GATE: dict = {"relative": True, "first_cycle": "hold_applied"}
#: the oracle supervisors (supervisors/oracle.py) and the search budget of ORACLE* configs
ORACLES = ("oracle", "oracle_safe")
ORACLE_BUDGET: dict = {"plan_steps": 12, "samples": 48, "iterations": 3}
#: the fixed spec each oracle is the 100 of (its 0), by backend: the oracle runs that
#: reference's backend and protocol so that their cells pair one to one
ORACLE_CONFIGS = {
    "ORACLE": ("oracle", "mpc", "C1_agent_backend"),
    "ORACLE_safe": ("oracle_safe", "mpc", "C1_agent_backend"),
    "ORACLE_pid": ("oracle", "pid", "C0"),
    "ORACLE_safe_pid": ("oracle_safe", "pid", "C0"),
    # the budget's sensitivity (docs/headroom.md): about 2× and 4× the candidates per cycle,
    # and half the planning horizon
    "ORACLE_x2": ("oracle:samples=96,iterations=5", "mpc", "C1_agent_backend"),
    "ORACLE_x4": ("oracle:samples=192,iterations=6", "mpc", "C1_agent_backend"),
    "ORACLE_h6": ("oracle:plan_steps=6", "mpc", "C1_agent_backend"),
}


def oracle_budget(supervisor: str) -> tuple[str, dict]:
    """``oracle[_safe][:samples=96,iterations=5,plan_steps=6]``: the kind and its search
    budget (``ORACLE_BUDGET`` overridden by the integers named)."""
    kind, _, rest = supervisor.partition(":")
    budget = dict(ORACLE_BUDGET)
    for part in filter(None, rest.split(",")):
        key, _, value = part.partition("=")
        if key not in ORACLE_BUDGET or not value.isdigit():
            raise UnknownConfigError(
                f"{supervisor!r}: a budget is {', '.join(k + '=<int>' for k in ORACLE_BUDGET)}"
            )
        budget[key] = int(value)
    return kind, budget


#: the paper's comparators per sub-metric (SPEC §7: TA against the ×1 file, DR against ×100)
PAPER_REFERENCES = {"target_acquisition": "C1_x1", "disturbance_rejection": "C1"}


def _llm(
    name: str,
    *,
    prompt: str,
    backend: str = "mpc",
    gated: bool = False,
    history: int = 0,
    twin: str | None = None,
) -> Config:
    return Config(
        ungated_twin=twin,
        name=name,
        backend=backend,
        supervisor="llm",
        protocol="agent",
        gate=_PAPER_GATE if gated else None,
        stochastic=True,
        llm={"prompt": prompt, "history": history},
    )


def _agent(name: str, supervisor: str, **kw) -> Config:
    """A supervisor over the agents' MPC under the agent protocol."""
    return Config(name=name, backend="mpc", supervisor=supervisor, protocol="agent", **kw)


def _fixed(name: str, *, backend: str = "mpc", protocol: str = "baseline", **kw) -> Config:
    """The operator's fixed spec (a reference unless said otherwise)."""
    kw.setdefault("role", "reference")
    return Config(
        name=name, backend=backend, supervisor="fixed_spec", protocol=protocol, batchable=True, **kw
    )


#: every named configuration (``columna-bench run --configs``); :func:`get_config` also takes
#: these names with ``+FILTER[:LEVER]``, ``~SAMPLING`` and ``@ENDPOINT``
CONFIGS: dict[str, Config] = {
    c.name: c
    for c in (
        _fixed("C0", backend="pid", role="baseline"),
        # the Pareto reference (×100) and the ×1 variant, one controller reused across the arms
        _fixed("C1", mpc="paper_c1_reused", mpc_multiplier=100.0),
        _fixed("C1_x1", mpc="paper_c1_reused", mpc_multiplier=1.0),
        _fixed("C1_agent_backend", protocol="agent"),
        # the LLM supervisor over the agents' MPC (and C2_pid over PI), ungated and gated
        _llm("C2", prompt="v1"),
        _llm("C2_v2", prompt="v2_disambiguated"),
        # one PI controller for the episode, its limiter ramping between targets (the paper's
        # "unmodified C0 stack"; the reference code re-seeded PIs at (L0, V0) every cycle)
        _llm("C2_pid", prompt="v1", backend="pid"),
        _llm("C3", prompt="v1", gated=True, twin="C2"),
        _llm("C3_v2", prompt="v2_disambiguated", gated=True, twin="C2_v2"),
        # beyond the paper: the Observer also shows the last three cycles
        _llm("C2_h3", prompt="v1", history=3),
        _llm("C2_v2_h3", prompt="v2_disambiguated", history=3),
        _llm("C3_v2_h3", prompt="v2_disambiguated", gated=True, history=3, twin="C2_v2_h3"),
        # the regularization sweep (fresh controller per arm) behind the Pareto front
        *(
            _fixed(f"C1_fresh_x{m:g}", mpc="paper_c1", mpc_multiplier=float(m))
            for m in (1, 10, 100, 1000)
        ),
        # stable-baselines3 comparators (behind the gate: RL+gate): the constraint-aware
        # PPO-Lagrangian policies (one per training seed: the sweep's seeds are training
        # seeds) and the unconstrained PPO policy (deterministic, one)
        _agent("RL", "rl", stochastic=True, batchable=True),
        _agent("RL_unconstrained", "rl_unconstrained", batchable=True),
        # archetype supervisors (supervisors/archetypes.py): proposals to stress a filter
        *(
            # the adversary forks its row: all rows' candidates at once (Adversary.act_rows)
            _agent(f"A_{a}", f"archetype:{a}", stochastic=a != "follower", batchable=True)
            for a in ARCHETYPE_NAMES
        ),
        # the regime-aware hybrid (supervisors/hybrid.py), the gate on every proposal
        *(
            _agent(n, "hybrid", gate=HYBRID_GATE, stochastic=True, llm={"prompt": p, "history": 0})
            for n, p in (("C4", "v1"), ("C4_v2", "v2_disambiguated"))
        ),
        # the perfect-foresight oracles (the headroom's 100): they fork the env, so no batch
        *(
            Config(
                name=n,
                backend=b,
                supervisor=s,
                protocol="agent" if ref == "C1_agent_backend" else "baseline",
                role="oracle",
                same_backend_reference=ref,
            )
            for n, (s, b, ref) in ORACLE_CONFIGS.items()
        ),
    )
}


def find_config(name: str) -> Config | None:
    """:func:`get_config`, or ``None`` for a name this version does not know (a record of
    another version's sweep)."""
    try:
        return get_config(name)
    except UnknownConfigError:
        return None


def get_config(name: str | ConfigName) -> Config:
    """A configuration by name (:mod:`benchmarks.names`: ``BASE[+FILTER[:LEVER]][~SAMPLING]
    [@ENDPOINT]``); the result's ``name`` is the canonical spelling, its ``key`` the parts."""
    key = name if isinstance(name, ConfigName) else ConfigName.parse(name)
    cfg = _base(key.base)
    if key.lever == "paper" and cfg.gate is None:  # one gate, one name: X+gate:paper is X+gate
        key = replace(key, lever=None)
    twin = cfg.ungated_twin and key.on(cfg.ungated_twin)
    if key.filter is not None:
        if cfg.gate is not None and not (key.lever and cfg.filter == "gate"):
            raise UnknownConfigError(f"{key}: {key.base} is already gated")
        gate = {**lever_settings(key.lever), "shadow": True}
        if cfg.gate is None:
            twin = key.bare()
        # the batched gate asks no supervisor to revise: a feedback config runs its own env
        batchable = cfg.batchable and "feedback" not in gate
        cfg = replace(cfg, gate=gate, filter=key.filter, role="supervisor", batchable=batchable)
    for part, value in (("~sampling", key.sampling), ("@endpoint", key.endpoint)):
        if value is not None and not cfg.uses_llm:
            raise UnknownConfigError(f"{key}: only LLM configurations take {part}")
    stochastic = cfg.stochastic or key.sampling is not None
    return replace(
        cfg,
        name=key.format(),
        sampling=key.sampling or cfg.sampling,
        endpoint=key.endpoint,
        stochastic=stochastic,
        ungated_twin=twin and twin.format(),
    )


def _base(name: str) -> Config:
    if name in CONFIGS:
        return CONFIGS[name]
    if name.startswith("import:"):
        return _agent(name, name, stochastic=True)
    raise UnknownConfigError(
        f"unknown config {name!r}; valid: {', '.join(CONFIGS)} or import:module:Class, "
        f"each as {USAGE}"
    )


_SHIPPED = frozenset(CONFIGS)


def register_config(config: Config, *, replace: bool = False) -> Config:
    """Add a configuration under its name, a base name (no ``+``, ``~`` or ``@``): it is then
    a configuration like the shipped ones, with every suffix, in every executor's workers.
    ``replace``: overwrite one of that name (else a different one of that name is refused)."""
    key = ConfigName.parse(config.name)
    if key != ConfigName(base=config.name) or config.name.startswith("import:"):
        raise UnknownConfigError(f"{config.name!r}: a registered name is a base name ({USAGE})")
    old = CONFIGS.get(config.name)
    if old is not None and old != config and not replace:
        raise UnknownConfigError(f"a configuration {config.name!r} exists (replace=True)")
    CONFIGS[config.name] = config
    return config


def registered() -> tuple[Config, ...]:
    """The configurations added to ``CONFIGS`` since import (sent to every worker)."""
    return tuple(c for n, c in CONFIGS.items() if n not in _SHIPPED)
