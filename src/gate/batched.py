"""``BatchedCounterfactualGate``: the counterfactual gate over N columns at once."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from columna_gym.env import episode_ended
from columna_gym.vector import ColumnAVectorEnv

from .errors import GateConfigurationError
from .records import GateDecision
from .wrapper import CounterfactualGate, decide_rows

__all__ = ["BatchedCounterfactualGate"]


class BatchedCounterfactualGate(VectorWrapper):
    """:class:`~gate.CounterfactualGate` over a :class:`~columna_gym.vector.ColumnAVectorEnv`:
    every step forks all N columns and judges the N proposals in one batched simulation.

    Takes the single gate's keyword arguments; row i's decisions are those a single gate
    would take on sub-env i (``tests/test_vector_env.py``) and are kept in ``gates[i]``
    (``gates[i].decisions``, ``rows()``, ``summary()``). ``info["gate"]`` is an object array
    of the decisions' dicts; a fatal block ends its row with the env's trip penalty (the row
    is then reset as the vector env's autoreset mode says). ``timings`` holds
    (step, seconds) of each step's judgement of all rows (not the shadow label's forks).
    ``filter_cls``: another filter with the gate's interface (``gate.filters``): its rows are
    judged one by one, the shadow label's forks still in one batch.
    """

    def __init__(
        self, env: ColumnAVectorEnv, *, filter_cls: type | None = None, **gate_kwargs: Any
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ColumnAVectorEnv):
            raise GateConfigurationError(
                f"BatchedCounterfactualGate needs a ColumnAVectorEnv, got {type(base).__name__}"
            )
        if env is not base:  # its step drives the env's rows directly (``active``)
            raise GateConfigurationError(
                f"BatchedCounterfactualGate wraps the ColumnAVectorEnv itself, got it inside "
                f"{type(env).__name__}: put other wrappers around the gate"
            )
        if base.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP:
            raise GateConfigurationError(
                "the batched gate supports the NEXT_STEP and DISABLED autoreset modes"
            )
        self.venv = base
        cls = filter_cls or CounterfactualGate
        if not issubclass(cls, CounterfactualGate):
            raise GateConfigurationError(f"filter_cls {cls!r} is not a CounterfactualGate")
        self.gates = [cls(e, **gate_kwargs) for e in base.row_envs]
        estimated = [i for i, g in enumerate(self.gates) if g.knowledge == "estimate"]
        if estimated:
            raise GateConfigurationError(
                f"rows {estimated} measure with analyzers or run a drawn plant: their gate "
                "judges on an estimate (knowledge='estimate'), which the batched gate does not "
                "run; pass knowledge='plant' to judge on the true plant, or use one "
                "CounterfactualGate per single env"
            )
        if self.gates[0].feedback is not None:
            raise GateConfigurationError(
                "the batched gate does not ask supervisors to revise (feedback=...): use one "
                "CounterfactualGate per single env"
            )
        g0 = self.gates[0]
        self.horizon_min, self.envelope, self.admission = g0.horizon_min, g0.envelope, g0.admission
        self.shadow = g0.shadow
        self.timings: list[tuple[int, float]] = []
        self._steps = 0
        self._last_obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        mask = None if not options else options.get("reset_mask")
        rows = range(self.num_envs) if mask is None else np.flatnonzero(mask)
        for i in rows:
            self.gates[i].begin_episode(obs[i])
        self._last_obs = obs.copy() if self._last_obs is None else self._last_obs
        self._last_obs[list(rows)] = obs[list(rows)]
        return obs, info

    def step(self, actions, *, active: np.ndarray | None = None):
        """As ``ColumnAVectorEnv.step``; rows outside ``active`` are neither judged nor
        stepped."""
        v, n = self.venv, self.num_envs
        actions = np.asarray(actions)
        if actions.shape[:1] != (n,):
            from columna_gym.errors import InvalidInputError

            raise InvalidInputError("actions", f"expected {n} rows, got shape {actions.shape}")
        resetting = v.done if v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP else None
        deciding = np.ones(n, bool) if resetting is None else ~resetting
        if active is not None:
            deciding &= np.asarray(active, bool)
        if (ended := deciding & v.done).any():  # before judging (DISABLED), as the vector env
            raise episode_ended(np.flatnonzero(ended))
        decisions = self._decide(actions, np.flatnonzero(deciding))
        executed = np.full((n, 2), 0.5)  # rows that do not step (fatal) keep a finite action
        fatal = np.zeros(n, bool)
        for i, d in decisions.items():
            if d.verdict == "fatal":
                fatal[i] = True
            else:  # through float32, as the single gate hands it to the env
                executed[i] = np.asarray(d.executed, dtype=np.float32)
        pen = {i: self._penalty(i) for i in np.flatnonzero(fatal)}
        obs, rew, term, trunc, info = v.step(executed, active=deciding & ~fatal)
        for i in np.flatnonzero(fatal):
            obs[i] = self._last_obs[i]
            rew[i] = pen[i]
            term[i] = True
        if fatal.any():
            v.mark_done(np.flatnonzero(fatal))
        gate_info = np.full(n, None, object)
        fatal_info = np.full(n, None, object)
        for i, d in decisions.items():
            self.gates[i].record(d)
            gate_info[i] = d.to_dict()
            if d.verdict == "fatal":
                fatal_info[i] = (
                    f"gate blocked the first proposal ({d.trigger}) with nothing accepted to "
                    "substitute"
                )
        has = np.array([g is not None for g in gate_info])
        info["gate"], info["_gate"] = gate_info, has
        info["fatal"], info["_fatal"] = fatal_info, fatal
        if resetting is not None:
            for i in np.flatnonzero(resetting):
                self.gates[i].begin_episode(obs[i])
        self._last_obs = obs.copy()
        self._steps += 1
        return obs, rew, term, trunc, info

    def _penalty(self, i: int) -> float:
        """The env's trip penalty for row i now (0.0 under reward contract v0)."""
        return -self.venv.trip_penalty()[i] if self.venv.reward_contract == "v1" else 0.0

    def _decide(self, actions: np.ndarray, rows: np.ndarray) -> dict[int, GateDecision]:
        gates = [self.gates[i] for i in rows]
        out, t_judge = decide_rows(gates, self.venv, rows, actions[rows])
        if t_judge is not None:
            self.timings.append((self._steps, t_judge))
        return out
