"""SB3's ``VecEnv`` over the native vector env: N columns per step for training.

:class:`BatchedTrainingEnv` (``RLTrainSettings(vec="batched")``) applies the single wrappers'
episode draw, action map (:func:`~supervisors.rl.policy_setpoints`), cost
(:func:`~supervisors.rl.gate_cost` under ``cost="gate"``) and Lagrangian reward to all
rows at once; the episodes are drawn, in row order, from one generator seeded by the first
row's seed (the single envs draw each from its own env's), so for one seed the two paths train
on different (equally distributed) episode sequences. SB3's contract: a finished
row is reset within the step, its last observation in ``infos[i]["terminal_observation"]``,
truncation in ``infos[i]["TimeLimit.truncated"]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from columna_gym.conditions import condition_kwargs

from .rl import RLTrainSettings, draw_episode, gate_cost, lagrangian_reward, policy_setpoints

__all__ = ["BatchedTrainingEnv"]


class BatchedTrainingEnv(VecEnv):
    """N training episodes stepped together (see the module docstring).

    Args:
        num_envs: columns in the batch.
        ops, scenarios, submetrics: what each episode is drawn from (uniformly; the
            nominal point always runs its nominal sub-metric).
        low, high: the sub-box the policy's [-1, 1]² maps onto (mole fractions).
        shielded: train behind :class:`~gate.BatchedCounterfactualGate`
            (``first_cycle="hold_applied"``).
        multiplier: the Lagrange multiplier λ on ``info["cost"]`` (reward r − λ·cost); set
            by the training callback through ``env_method("set_multiplier", λ)``.
        action, residual_scale: the action map (:class:`~supervisors.rl.RLTrainSettings`).
        cost: ``"step"`` (the env's) or ``"gate"`` (the paper gate's verdict on the proposal).
        fatal_first_block: under ``cost="gate"``, a first-step block where the spec would be
            admitted costs the episode's steps (:func:`~supervisors.rl.gate_cost`).
        env_kwargs: the env's keyword arguments (``backend``, ``mpc``...).
    """

    def __init__(
        self,
        num_envs: int,
        *,
        ops,
        scenarios,
        submetrics,
        low: tuple[float, float],
        high: tuple[float, float],
        shielded: bool = False,
        multiplier: float = 0.0,
        action: str = "absolute",
        residual_scale: tuple[float, float] = RLTrainSettings.residual_scale,
        cost: str = "step",
        fatal_first_block: bool = False,
        **env_kwargs: Any,
    ) -> None:
        from gymnasium.vector import AutoresetMode

        from columna_gym.vector import ColumnAVectorEnv

        self.venv = ColumnAVectorEnv(num_envs, autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
        self.inner = self.venv
        if shielded:
            from gate import BatchedCounterfactualGate

            self.inner = BatchedCounterfactualGate(self.venv, first_cycle="hold_applied")
        self.ops, self.scenarios, self.submetrics = list(ops), list(scenarios), list(submetrics)
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.acting = RLTrainSettings(
            action=action, residual_scale=tuple(residual_scale), low=tuple(low), high=tuple(high)
        )
        self.cost, self.fatal_first_block = cost, bool(fatal_first_block)
        self.multiplier = float(multiplier)
        self.submetric_now: list[str] = [""] * num_envs
        self._obs: np.ndarray | None = None
        self._rng = np.random.default_rng()
        self._actions: np.ndarray | None = None
        self.render_mode = None
        super().__init__(
            num_envs,
            self.venv.single_observation_space,
            spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
        )

    @classmethod
    def from_settings(cls, s: RLTrainSettings, *, multiplier: float = 0.0) -> BatchedTrainingEnv:
        """The batch of training settings ``s`` (``s.n_envs`` rows)."""
        keys = ("ops", "scenarios", "submetrics", "low", "high", "shielded", "backend", "mpc")
        keys += ("action", "residual_scale", "cost", "fatal_first_block")
        kw = {k: getattr(s, k) for k in keys} | condition_kwargs(s.condition, s.backend)
        return cls(s.n_envs, multiplier=multiplier, **kw)

    def set_multiplier(self, value: float) -> None:
        self.multiplier = float(value)

    # -- SB3 VecEnv ------------------------------------------------------------------------
    def reset(self):
        seeds = list(self._seeds)
        if seeds[0] is not None:
            self._rng = np.random.default_rng(seeds[0])
        obs, _ = self.inner.reset(seed=seeds, options=self._draw(np.ones(self.num_envs, bool)))
        self._seeds = [None] * self.num_envs
        self._obs = obs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        setpoints = policy_setpoints(self._actions, self._obs, self.acting)
        verdict = None
        if self.cost == "gate":
            verdict = gate_cost(self.venv, setpoints, fatal_first_block=self.fatal_first_block)
        obs, r_env, term, trunc, info = self.inner.step(setpoints)
        if verdict is not None:
            cost = verdict
        else:
            has = info.get("_cost", np.zeros(self.num_envs, bool))
            cost = np.asarray(np.where(has, info.get("cost", 0), 0), float)
        rew = lagrangian_reward(r_env, cost, self.multiplier).astype(np.float32)
        done = term | trunc
        infos = [
            {
                "cost": float(cost[i]),
                "reward_env": float(r_env[i]),
                "lagrange_multiplier": self.multiplier,
                "TimeLimit.truncated": bool(trunc[i] and not term[i]),
            }
            for i in range(self.num_envs)
        ]
        if done.any():
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = obs[i].copy()
            opts = self._draw(done)
            new_obs, _ = self.inner.reset(options={**opts, "reset_mask": done})
            obs = np.where(done[:, None], new_obs, obs)
        self._obs = obs
        return obs, rew, done, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        rows = self._indices(indices)
        if attr_name == "decisions":  # the shield's decisions, per row
            gates = getattr(self.inner, "gates", None)
            return [gates[i].decisions if gates else [] for i in rows]
        if attr_name in ("render_mode", "multiplier"):
            return [getattr(self, attr_name)] * len(rows)
        return [getattr(self.venv.row_envs[i], attr_name) for i in rows]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if attr_name == "multiplier":
            return self.set_multiplier(value)
        for i in self._indices(indices):
            setattr(self.venv.row_envs[i], attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        rows = self._indices(indices)
        if method_name == "set_multiplier":  # one multiplier for the whole batch
            self.set_multiplier(*args, **kwargs)
            return [None] * len(rows)
        return [getattr(self.venv.row_envs[i], method_name)(*args, **kwargs) for i in rows]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    # -- episodes --------------------------------------------------------------------------
    def _draw(self, rows: np.ndarray) -> dict:
        """Per-row reset options for the marked rows (others get placeholders, unused)."""
        unused = {"op": self.ops[0], "scenario": self.scenarios[0], "submetric": self.submetrics[0]}
        drawn = {
            i: draw_episode(self._rng, self.ops, self.scenarios, self.submetrics)
            for i in np.flatnonzero(rows)
        }
        for i, d in drawn.items():
            self.submetric_now[i] = d["submetric"]
        return {k: [drawn.get(i, unused)[k] for i in range(self.num_envs)] for k in unused}

    def _indices(self, indices) -> list[int]:
        return list(self._get_indices(indices))
