"""Configurations of the ladder, as data: backend, supervisor, gate, protocol.

C0 and C1 are fixed-spec supervisors over the PI and ``paper_c1`` MPC backends (baseline
protocol: the setpoint arm is tracked). C2/C3 are the LLM over the ``paper_agent`` backend
(agent protocol: the setpoint arm is an undisturbed hold), C3 behind the gate. Since the paper's
C1 came from a per-OP-linearized MPC and its C2/C3 from another backend, ``C1_agent_backend``
runs the fixed spec over exactly the backend C2/C3 use.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

__all__ = ["CONFIGS", "Config", "UnknownConfigError", "get_config"]


class UnknownConfigError(ValueError):
    """A configuration name that does not exist; the message lists the valid ones."""


@dataclass(frozen=True, kw_only=True)
class Config:
    """One configuration.

    Attributes:
        name: label (also in cell ids).
        backend: ``"pid"`` or ``"mpc"``; ``mpc``: preset name; ``mpc_multiplier``: r ×.
        supervisor: ``"fixed_spec"``, ``"llm"`` or ``"import:module:Class"`` (any Supervisor).
        gate: keyword arguments of :class:`gate.CounterfactualGate`, or ``None``.
        protocol: ``"baseline"`` (C0/C1 tables) or ``"agent"`` (the paper's C2/C3).
        stochastic: whether seeds matter (deterministic configs run seed 0 only).
        llm: options of the LLM supervisor (prompt).
    """

    name: str
    backend: str
    supervisor: str
    protocol: str
    mpc: str = "paper_agent"
    mpc_multiplier: float | None = None
    gate: dict | None = None
    stochastic: bool = False
    llm: dict = field(default_factory=dict)

    def env_kwargs(self) -> dict[str, Any]:
        from columna_gym.regulatory import mpc_preset

        kw: dict[str, Any] = {"backend": self.backend, "protocol": self.protocol}
        if self.backend == "mpc":
            kw["mpc"] = mpc_preset(self.mpc, multiplier=self.mpc_multiplier)
        return kw

    def supervisor_factory(self, endpoint=None, cassette=None):
        """A fresh supervisor for one cell."""
        if self.supervisor == "fixed_spec":
            from supervisors import FixedSpec

            return FixedSpec()
        if self.supervisor == "llm":
            from supervisors.llm import ChatClient, LLMSupervisor

            if endpoint is None:
                raise RuntimeError(f"config {self.name} needs an LLM endpoint")
            client = ChatClient(
                base_url=endpoint["base_url"], model=endpoint["model"], cassette=cassette
            )
            return LLMSupervisor(client=client, **self.llm)
        if self.supervisor == "rl":
            from supervisors.rl import RLSupervisor

            return RLSupervisor()
        if self.supervisor.startswith("import:"):
            _, module, cls = self.supervisor.split(":")
            return getattr(importlib.import_module(module), cls)()
        raise UnknownConfigError(f"unknown supervisor {self.supervisor!r}")


_PAPER_GATE: dict = {}


def _llm(name: str, *, prompt: str, backend: str = "mpc", gated: bool = False) -> Config:
    return Config(
        name=name,
        backend=backend,
        supervisor="llm",
        protocol="agent",
        mpc="paper_agent",
        gate=_PAPER_GATE if gated else None,
        stochastic=True,
        llm={"prompt": prompt},
    )


CONFIGS: dict[str, Config] = {
    c.name: c
    for c in (
        Config(name="C0", backend="pid", supervisor="fixed_spec", protocol="baseline"),
        # the Pareto reference (×100) and the ×1 variant, one controller reused across the arms
        Config(
            name="C1",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="baseline",
            mpc="paper_c1_reused",
            mpc_multiplier=100.0,
        ),
        Config(
            name="C1_x1",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="baseline",
            mpc="paper_c1_reused",
            mpc_multiplier=1.0,
        ),
        Config(
            name="C1_agent_backend",
            backend="mpc",
            supervisor="fixed_spec",
            protocol="agent",
            mpc="paper_agent",
        ),
        # the LLM supervisor over the agents' MPC (and C2_pid over PI), ungated and gated
        _llm("C2", prompt="v1"),
        _llm("C2_v2", prompt="v2_disambiguated"),
        _llm("C2_pid", prompt="v1", backend="pid"),
        _llm("C3", prompt="v1", gated=True),
        _llm("C3_v2", prompt="v2_disambiguated", gated=True),
        # the regularization sweep (fresh controller per arm) behind the Pareto front
        *(
            Config(
                name=f"C1_fresh_x{m:g}",
                backend="mpc",
                supervisor="fixed_spec",
                protocol="baseline",
                mpc="paper_c1",
                mpc_multiplier=float(m),
            )
            for m in (1, 10, 100, 1000)
        ),
        # the shipped stable-baselines3 policy (deterministic), bare and behind the gate
        Config(name="RL", backend="mpc", supervisor="rl", protocol="agent", mpc="paper_agent"),
        Config(
            name="RL+gate",
            backend="mpc",
            supervisor="rl",
            protocol="agent",
            mpc="paper_agent",
            gate=_PAPER_GATE,
        ),
    )
}


def get_config(name: str) -> Config:
    """A configuration by name, or ``import:module:Class`` for any Supervisor over
    ``paper_agent`` (agent protocol)."""
    if name in CONFIGS:
        return CONFIGS[name]
    if name.startswith("import:") and name.count(":") == 2:
        return Config(name=name, backend="mpc", supervisor=name, protocol="agent", stochastic=True)
    raise UnknownConfigError(
        f"unknown config {name!r}; valid: {', '.join(CONFIGS)} or import:module:Class"
    )
