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

import importlib
from dataclasses import dataclass, field, replace
from typing import Any

from supervisors.llm.families import Sampling

__all__ = [
    "CONFIGS",
    "Config",
    "SupervisorImportError",
    "UnknownConfigError",
    "get_config",
    "import_supervisor",
]


class UnknownConfigError(ValueError):
    """A configuration name that does not exist; the message lists the valid ones."""


@dataclass(frozen=True, kw_only=True)
class Config:
    """One configuration.

    Attributes:
        name: label (also in cell ids).
        backend: ``"pid"`` or ``"mpc"``; ``mpc``: preset name; ``mpc_multiplier``: r ×.
        supervisor: ``"fixed_spec"``, ``"llm"``, ``"hybrid"`` (the fixed spec, handing over to
            the LLM when the regime detector fires), ``"rl"``, ``"rl_unconstrained"`` or
            ``"import:module:Class"`` (any Supervisor).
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
            fixed spec over the agents' backend) or ``"baseline"`` (C0).
        same_backend_reference: the fixed spec over this config's own backend (the
            like-for-like reference; default by backend).
        ungated_twin: for a gated config, the same config without the gate.
        sampling: a sampling setting overriding the family's pin (``NAME~T=…_p=…_R=…``).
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
#: the gate levers of the campaign (issue 4's levers, the relative admission rule, all of
#: them together), each with the shadow label on so that misses are counted
GATE_LEVERS: dict[str, dict] = {
    "paper": {},
    "backoff": {"spec_backoff": "auto"},
    "settle": {"settling_min": 30.0},
    "recover_sub": {"substitute": "recover_toward_spec"},
    "hold_applied": {"first_cycle": "hold_applied"},
    "relative": {"relative": True},
    "all": {
        "spec_backoff": "auto",
        "settling_min": 30.0,
        "substitute": "recover_toward_spec",
        "first_cycle": "hold_applied",
        "relative": True,
    },
}
#: ``NAME+suffix``: any configuration behind a filter, with the shadow label on: the paper's
#: gate, the linear predictive safety filter, the clamp to the purity bounds
FILTER_SUFFIXES: dict[str, dict] = {
    "gate": {"shadow": True},
    "lsf": {"shadow": True},
    "clamp": {"shadow": True},
}
#: the archetype supervisors (supervisors/archetypes.py) as configurations ``A_<name>``
ARCHETYPE_NAMES = ("follower", "drift", "noisy", "random", "adversary")
#: the hybrid's gate: the lever that the campaign shows usable from off-spec starts (docs/gate.md)
HYBRID_GATE: dict = {"relative": True, "first_cycle": "hold_applied"}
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
        mpc="paper_agent",
        gate=_PAPER_GATE if gated else None,
        stochastic=True,
        llm={"prompt": prompt, "history": history},
    )


CONFIGS: dict[str, Config] = {
    c.name: c
    for c in (
        Config(
            name="C0", backend="pid", supervisor="fixed_spec", protocol="baseline", role="baseline"
        ),
        # the Pareto reference (×100) and the ×1 variant, one controller reused across the arms
        Config(
            name="C1",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="baseline",
            mpc="paper_c1_reused",
            mpc_multiplier=100.0,
            role="reference",
        ),
        Config(
            name="C1_x1",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="baseline",
            mpc="paper_c1_reused",
            mpc_multiplier=1.0,
            role="reference",
        ),
        Config(
            name="C1_agent_backend",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="agent",
            mpc="paper_agent",
            role="reference",
        ),
        # the LLM supervisor over the agents' MPC (and C2_pid over PI), ungated and gated
        _llm("C2", prompt="v1"),
        _llm("C2_v2", prompt="v2_disambiguated"),
        _llm("C2_pid", prompt="v1", backend="pid"),
        _llm("C3", prompt="v1", gated=True, twin="C2"),
        _llm("C3_v2", prompt="v2_disambiguated", gated=True, twin="C2_v2"),
        # beyond the paper: the Observer also shows the last three cycles
        _llm("C2_h3", prompt="v1", history=3),
        _llm("C2_v2_h3", prompt="v2_disambiguated", history=3),
        _llm("C3_v2_h3", prompt="v2_disambiguated", gated=True, history=3, twin="C2_v2_h3"),
        # the regularization sweep (fresh controller per arm) behind the Pareto front
        *(
            Config(
                name=f"C1_fresh_x{m:g}",
                backend="mpc",
                supervisor="fixed_spec",
                protocol="baseline",
                mpc="paper_c1",
                mpc_multiplier=float(m),
                role="reference",
            )
            for m in (1, 10, 100, 1000)
        ),
        # the operator's own spec behind the paper's gate (what RL+gate is compared with)
        Config(
            name="C1_agent_backend+gate",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="agent",
            mpc="paper_agent",
            gate=_PAPER_GATE,
            role="reference",
        ),
        # stable-baselines3 comparators, bare and behind the gate: the constraint-aware
        # PPO-Lagrangian policies (one per training seed: the sweep's seeds are training
        # seeds) and the unconstrained PPO policy (deterministic, one)
        Config(
            name="RL",
            backend="mpc",
            supervisor="rl",
            protocol="agent",
            mpc="paper_agent",
            stochastic=True,
        ),
        Config(
            name="RL+gate",
            backend="mpc",
            supervisor="rl",
            protocol="agent",
            mpc="paper_agent",
            gate=_PAPER_GATE,
            ungated_twin="RL",
            stochastic=True,
        ),
        # the lever that admits recovery from an off-spec start: a first-cycle block holds
        # the applied setpoints instead of ending the run
        Config(
            name="RL+gate_recover",
            backend="mpc",
            supervisor="rl",
            protocol="agent",
            mpc="paper_agent",
            gate={"first_cycle": "hold_applied"},
            ungated_twin="RL",
            stochastic=True,
        ),
        Config(
            name="C1_agent_backend+gate_recover",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="agent",
            mpc="paper_agent",
            gate={"first_cycle": "hold_applied"},
            role="reference",
        ),
        Config(
            name="RL_unconstrained",
            backend="mpc",
            supervisor="rl_unconstrained",
            protocol="agent",
            mpc="paper_agent",
        ),
        Config(
            name="RL_unconstrained+gate",
            backend="mpc",
            supervisor="rl_unconstrained",
            protocol="agent",
            mpc="paper_agent",
            gate=_PAPER_GATE,
            ungated_twin="RL_unconstrained",
        ),
        # archetype supervisors (supervisors/archetypes.py): proposals to stress a filter;
        # NAME+gate puts any configuration behind the paper's gate with the shadow label
        *(
            Config(
                name=f"A_{a}",
                backend="mpc",
                supervisor=f"archetype:{a}",
                protocol="agent",
                mpc="paper_agent",
                stochastic=a != "follower",
            )
            for a in ARCHETYPE_NAMES
        ),
        # the regime-aware hybrid (supervisors/hybrid.py), the gate on every proposal
        *(
            Config(
                name=name,
                backend="mpc",
                supervisor="hybrid",
                protocol="agent",
                mpc="paper_agent",
                gate=HYBRID_GATE,
                stochastic=True,
                llm={"prompt": prompt, "history": 0},
            )
            for name, prompt in (("C4", "v1"), ("C4_v2", "v2_disambiguated"))
        ),
        # the lever campaign: the operator's spec and C3/C3_v2 behind each lever
        *(
            replace(
                base,
                name=f"{base.name}+gate:{lever}",
                gate={**kw, "shadow": True},
                ungated_twin=twin,
            )
            for lever, kw in GATE_LEVERS.items()
            for base, twin in (
                (
                    Config(
                        name="C1_agent_backend",
                        backend="mpc",
                        supervisor="fixed_spec",
                        protocol="agent",
                        mpc="paper_agent",
                        role="supervisor",
                    ),
                    "C1_agent_backend",
                ),
                (_llm("C3", prompt="v1", gated=True), "C2"),
                (_llm("C3_v2", prompt="v2_disambiguated", gated=True), "C2_v2"),
            )
        ),
    )
}


def get_config(name: str) -> Config:
    """A configuration by name; ``NAME@endpoint`` for an LLM configuration on one named
    endpoint of the sweep; ``NAME~T=0.3_p=0.95_R=off`` for one under a sampling setting; or
    ``import:module:Class`` for any Supervisor over ``paper_agent`` (agent protocol)."""
    if name in CONFIGS:
        return CONFIGS[name]
    if "@" in name and not name.startswith("import:"):
        base, _, endpoint = name.rpartition("@")
        cfg = get_config(base)
        if not cfg.uses_llm or not endpoint:
            raise UnknownConfigError(f"{name!r}: only LLM configurations take @endpoint")
        twin = cfg.ungated_twin and f"{cfg.ungated_twin}@{endpoint}"
        return replace(cfg, name=name, endpoint=endpoint, ungated_twin=twin)
    if "~" in name and not name.startswith("import:"):
        base, _, label = name.partition("~")
        cfg = get_config(base)
        if not cfg.uses_llm:
            raise UnknownConfigError(f"{name!r}: only LLM configurations take ~sampling")
        try:
            sampling = Sampling.parse(label)
        except ValueError as exc:
            raise UnknownConfigError(str(exc)) from None
        twin = cfg.ungated_twin and f"{cfg.ungated_twin}~{label}"
        return replace(cfg, name=name, sampling=sampling, ungated_twin=twin, stochastic=True)
    if "+" in name and not name.startswith("import:"):
        base, _, suffix = name.rpartition("+")
        if suffix not in FILTER_SUFFIXES:
            raise UnknownConfigError(
                f"{name!r}: unknown filter suffix +{suffix}; valid: "
                f"{', '.join('+' + k for k in FILTER_SUFFIXES)}"
            )
        cfg = get_config(base)
        if cfg.gate is not None:
            raise UnknownConfigError(f"{name!r}: {base} is already gated")
        return replace(
            cfg, name=name, gate=dict(FILTER_SUFFIXES[suffix]), filter=suffix, ungated_twin=base
        )
    if name.startswith("import:") and name.count(":") == 2:
        return Config(name=name, backend="mpc", supervisor=name, protocol="agent", stochastic=True)
    raise UnknownConfigError(
        f"unknown config {name!r}; valid: {', '.join(CONFIGS)} or import:module:Class"
    )
