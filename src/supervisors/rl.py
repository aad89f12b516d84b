"""The RL comparator: stable-baselines3 agents trained on ``columna_gym.ENV_ID`` itself.

:func:`train` trains through :class:`~columna_gym.NormalizedSetpointAction` on episodes drawn
from the settings' operating points, arms and sub-metrics (:class:`RLTrainSettings`), optionally
behind the counterfactual gate (``shielded``) or on a constraint cost with an adaptive
Lagrange multiplier (PPO-Lagrangian: the agent sees r − λ·cost, and after each rollout
λ ← max(0, λ + η·(mean cost − limit))). The cost is the step's own (a margin below 0 during
the step) or the paper gate's verdict on the proposal (:func:`proposal_cost`: would the gate
with the paper's levers block it?), whose budget :func:`spec_cost` measures on the operator's
fixed spec over the same training episodes. The action is absolute (the sub-box map) or a
residual around the operator's target (:func:`policy_setpoints`: action 0 is the fixed spec).
:func:`training_ops` draws training points away from the 16 grid points (held out for
evaluation); :class:`RLSupervisor` acts with a checkpoint (and its saved observation
normalization). See ``docs/rl.md``.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np

from columna_gym.conditions import CONDITIONS, condition_kwargs
from columna_gym.env import OBS_TARGET
from columna_gym.errors import InvalidInputError
from columna_gym.scenarios import AGENT_ARMS
from columna_gym.spec import NOMINAL_OP, is_nominal
from columna_gym.validation import is_count, is_finite_real
from columna_gym.wrappers import (
    BOX_HIGH,
    BOX_LOW,
    check_box,
    normalized_from_setpoint,
    setpoint_from_normalized,
)

__all__ = [
    "SHIPPED_POLICIES",
    "SHIPPED_POLICY",
    "LagrangianCost",
    "RLSettingsError",
    "RLSupervisor",
    "RLTrainSettings",
    "RandomizedEpisodes",
    "gate_cost",
    "lagrange_callback",
    "make_env",
    "policy_setpoints",
    "proposal_cost",
    "rl_recipe",
    "spec_cost",
    "train",
    "training_ops",
]

DATA = Path(__file__).resolve().parent / "data"
#: the unconstrained PPO policy (config ``RL_unconstrained``)
SHIPPED_POLICY = DATA / "ppo_columna.zip"
#: the constraint-aware PPO-Lagrangian policies, one per training seed (config ``RL``)
SHIPPED_POLICIES = {s: DATA / f"ppo_lagrangian_seed{s}.zip" for s in range(3)}
#: the observation indices of the operator's target for the next step (``OBS_FIELDS``)


class RLSettingsError(ValueError):
    """An :class:`RLTrainSettings` field outside its choices (the message lists them)."""


#: the choices of each enumerated setting (checked on construction: a typo in ``action`` would
#: train on one action map and act on the other)
_CHOICES = {
    "algo": ("ppo", "sac"),
    "vec": ("subproc", "dummy", "batched"),
    "action": ("absolute", "residual"),
    "constraint": ("none", "lagrangian"),
    "cost": ("step", "gate"),
    "condition": CONDITIONS,
}
#: ``RLTrainSettings.algo_kwargs``'s default (PPO's); under SAC it stands for SAC's own
_PPO_DEFAULTS = {"n_steps": 512, "batch_size": 64}
#: PPO's own keyword arguments, dropped from ``algo_kwargs`` when training SAC
_PPO_ONLY = ("n_steps", "n_epochs", "gae_lambda", "clip_range", "vf_coef", "normalize_advantage")


@dataclass(frozen=True, kw_only=True)
class RLTrainSettings:
    """Training settings (all options; the defaults produced the shipped policy).

    Attributes:
        algo: ``"ppo"`` or ``"sac"``.
        total_steps: environment steps (5-min supervisory steps).
        seed: seeds SB3, the envs and the episode draws.
        n_envs: vectorized envs: ``"subproc"`` processes, ``"dummy"`` (in process) or
            ``"batched"`` (one native vector env of n_envs columns stepped in one compiled
            call, :class:`~supervisors.sb3_vec.BatchedTrainingEnv`).
        ops, scenarios, submetrics: what episodes are drawn from (uniformly).
        backend, mpc: the regulatory layer under the policy (default: the agents' backend).
        condition: the measurement and plant condition of every training episode
            (``columna_gym.conditions``: ``"exact"``, ``"analyzer"`` — the policy sees the
            analyzers' samples — or ``"robust"``: analyzers and a plant drawn per episode).
        low, high: the action sub-box the policy's [-1, 1]² maps onto.
        action: ``"absolute"`` (the policy's [-1, 1]² onto [low, high]) or ``"residual"``
            (the operator's target + ``residual_scale`` · action, clipped to [low, high]:
            action 0 is the fixed spec).
        shielded: train behind the counterfactual gate (with ``cost="gate"`` its blocks are
            charged: the cost is the verdict on the proposal the shield judges).
        constraint: ``"none"`` or ``"lagrangian"`` (the cost with an adaptive multiplier).
        cost: ``"step"`` (``info["cost"]``: a margin below 0 during the step) or ``"gate"``
            (:func:`proposal_cost`: the paper gate would block the proposal).
        fatal_first_block: with ``cost="gate"``, a block at an episode's first step where
            the spec's proposal would be admitted costs the episode's steps, not 1
            (:func:`gate_cost`: behind the paper's gate it ends the run).
        cost_limit: the mean cost per step the multiplier aims at (``None``: the fixed
            spec's own mean cost on the training episodes, :func:`spec_cost`, measured at
            the start of training over ``budget_steps`` steps of the batch, times
            ``budget_fraction``: below 1, safer than the spec); lagrange_lr: its
            step η; lagrange_init: its start value.
        normalize: observation and reward normalization (SB3 ``VecNormalize``), its
            statistics saved beside the policy (``model.vecnorm.pkl``).
        eval_every: evaluation interval in env steps; eval_episodes per evaluation.
        torch_threads: ``torch.set_num_threads`` for training (``None``: torch's default).
        policy_kwargs, algo_kwargs: SB3's (under SAC, ``algo_kwargs`` without PPO's rollout
            keys, and SAC's own defaults for PPO's default ones).
    """

    algo: Literal["ppo", "sac"] = "ppo"
    total_steps: int = 60_000
    seed: int = 0
    n_envs: int = 2
    vec: Literal["subproc", "dummy", "batched"] = "subproc"
    ops: tuple[tuple[float, float], ...] = (
        NOMINAL_OP,
        (0.8, 0.45),
        (0.8, 0.55),
        (0.9, 0.5),
        (1.1, 0.5),
        (1.2, 0.45),
        (1.2, 0.55),
    )
    scenarios: tuple[str, ...] = AGENT_ARMS
    submetrics: tuple[str, ...] = ("target_acquisition", "disturbance_rejection")
    backend: str = "mpc"
    mpc: str = "paper_agent"
    condition: str = "exact"
    low: tuple[float, float] = BOX_LOW
    high: tuple[float, float] = BOX_HIGH
    action: Literal["absolute", "residual"] = "absolute"
    residual_scale: tuple[float, float] = (0.006, 0.006)
    shielded: bool = False
    constraint: Literal["none", "lagrangian"] = "none"
    cost: Literal["step", "gate"] = "step"
    fatal_first_block: bool = False
    cost_limit: float | None = 0.0
    budget_steps: int = 120
    budget_fraction: float = 1.0
    normalize: bool = False
    lagrange_lr: float = 0.05
    lagrange_init: float = 0.0
    eval_every: int = 5_000
    eval_episodes: int = 10
    torch_threads: int | None = 1
    policy_kwargs: dict = field(default_factory=lambda: {"net_arch": [64, 64]})
    algo_kwargs: dict = field(default_factory=lambda: dict(_PPO_DEFAULTS))

    def __post_init__(self) -> None:
        for name, choices in _CHOICES.items():
            if getattr(self, name) not in choices:
                raise RLSettingsError(
                    f"{name}={getattr(self, name)!r}: one of {', '.join(map(repr, choices))}"
                )
        if not 0.0 <= self.budget_fraction <= 1.0:
            raise RLSettingsError(f"budget_fraction={self.budget_fraction}: in [0, 1]")
        if self.budget_fraction != 1.0 and self.cost_limit is not None:
            raise RLSettingsError(
                "budget_fraction scales the spec's measured cost: it needs cost_limit=None"
            )
        if self.fatal_first_block and self.cost != "gate":
            raise RLSettingsError("fatal_first_block=True needs cost='gate' (a gate's verdict)")
        try:
            check_box(self.low, self.high)
        except InvalidInputError as e:
            raise RLSettingsError(f"low={self.low}, high={self.high}: {e}") from None
        self._check_counts()
        if not (
            len(self.residual_scale) == 2
            and all(is_finite_real(v) and v > 0 for v in self.residual_scale)
        ):
            raise RLSettingsError(f"residual_scale={self.residual_scale}: two reals > 0")
        for name in ("lagrange_lr", "lagrange_init", "cost_limit"):
            v = getattr(self, name)
            if not (v is None and name == "cost_limit") and not (is_finite_real(v) and v >= 0):
                raise RLSettingsError(f"{name}={v!r}: a finite real >= 0")
        if self.shielded and self.vec == "batched" and self.condition != "exact":
            raise RLSettingsError(
                f"shielded=True under condition={self.condition!r}: the batched gate judges on "
                "the true plant only; use vec='dummy' or 'subproc' (a gate per env), or "
                "condition='exact'"
            )

    def _check_counts(self) -> None:
        for name in ("total_steps", "n_envs", "eval_every", "eval_episodes"):
            v = getattr(self, name)
            if not (is_count(v) and v >= 1):
                raise RLSettingsError(f"{name}={v!r}: a whole number >= 1")
        for name in ("ops", "scenarios", "submetrics"):
            if not getattr(self, name):
                raise RLSettingsError(f"{name}: episodes are drawn from it, it cannot be empty")


def rl_recipe(seed: int, total_steps: int, **overrides) -> RLTrainSettings:
    """The settings of the shipped constraint-aware policies (config ``RL``) for one seed:
    PPO-Lagrangian through the vector env (64 columns), the residual action around the
    operator's target, the paper gate's verdict as the cost (a first-step block where the
    spec is admitted charged as fatal), its budget a quarter of the fixed spec's own cost on
    the training episodes, VecNormalize, 48 training OPs off the held-out grid (drawn with
    the seed). ``overrides`` replace fields (the tuning grid's variants)."""
    kw: dict = {
        "seed": seed,
        "total_steps": total_steps,
        "n_envs": 64,
        "vec": "batched",
        "ops": training_ops(48, seed=seed),
        "action": "residual",
        "cost": "gate",
        "fatal_first_block": True,
        "constraint": "lagrangian",
        "cost_limit": None,
        "budget_fraction": 0.25,
        "normalize": True,
        "lagrange_lr": 0.01,
        "eval_every": 10**9,  # the training curve is the batch's own episodes
        "policy_kwargs": {"net_arch": [64, 64], "log_std_init": -2.0},
        "algo_kwargs": {"n_steps": 32, "batch_size": 256, "learning_rate": 3e-4},
    }
    return RLTrainSettings(**(kw | overrides))


class RandomizedEpisodes(gym.Wrapper):
    """Draws (op, scenario, sub-metric) for every reset from the given lists."""

    def __init__(self, env: gym.Env, *, ops, scenarios, submetrics) -> None:
        super().__init__(env)
        self.ops, self.scenarios, self.submetrics = list(ops), list(scenarios), list(submetrics)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.env.reset(seed=seed)  # seeds the env's np_random, then draw with it
        rng = self.env.unwrapped.np_random
        opts = draw_episode(rng, self.ops, self.scenarios, self.submetrics)
        return self.env.reset(options={**opts, **(options or {})})


def draw_episode(rng: np.random.Generator, ops, scenarios, submetrics) -> dict:
    """One training episode's reset options, drawn uniformly: an op, its sub-metric (the
    nominal point always runs its nominal one) and a scenario."""
    op = ops[int(rng.integers(len(ops)))]
    sm = "nominal" if is_nominal(op) else submetrics[int(rng.integers(len(submetrics)))]
    return {"op": op, "scenario": scenarios[int(rng.integers(len(scenarios)))], "submetric": sm}


def lagrangian_reward(reward, cost, multiplier: float):
    """What the agent learns from: the env's reward minus λ·cost (scalars or rows)."""
    return reward - multiplier * cost


def training_ops(n: int, *, seed: int, margin: float = 0.02) -> tuple[tuple[float, float], ...]:
    """``n`` operating points drawn uniformly from the envelope F ∈ [0.8, 1.2] kmol/min,
    zF ∈ [0.45, 0.55], none near a grid point or the nominal point (relative distance below
    2.5·``margin`` in F and ``margin`` in zF at once): the 16 grid points stay held out for
    evaluation. A margin that leaves no room is an :class:`RLSettingsError`."""
    from columna_gym.operating_points import grid_points

    held = [*grid_points(include_nominal=False), NOMINAL_OP]
    rng = np.random.default_rng(seed)
    out: list[tuple[float, float]] = []
    for _ in range(1000 * n):  # bounded: a margin too wide to leave room would loop forever
        if len(out) == n:
            break
        F, z = float(rng.uniform(0.8, 1.2)), float(rng.uniform(0.45, 0.55))
        near = any(abs(F - a) / a < margin * 2.5 and abs(z - b) / b < margin for a, b in held)
        if not near:
            out.append((round(F, 4), round(z, 4)))
    if len(out) < n:
        raise RLSettingsError(f"margin={margin}: leaves no operating point off the grid")
    return tuple(out)


def policy_setpoints(action, obs, s: RLTrainSettings) -> np.ndarray:
    """The policy's actions in [-1, 1]² (one pair or rows; clipped) as setpoints (float32),
    given the observations they were chosen on: the sub-box map (``action="absolute"``) or
    the operator's target for the next step + ``residual_scale`` · action, clipped to the
    sub-box (``"residual"``). The one map of training (single and batched) and acting."""
    low, high = np.asarray(s.low, float), np.asarray(s.high, float)
    if s.action == "absolute":
        return setpoint_from_normalized(action, low, high)
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    target = np.asarray(obs, np.float64)[..., OBS_TARGET]
    return np.clip(target + a * np.asarray(s.residual_scale, float), low, high).astype(np.float32)


def proposal_cost(env, setpoints, *, rows=None) -> np.ndarray:
    """1.0 where the paper's gate would block the proposal, else 0.0: each setpoint held on
    its row for the gate's 30-min fork (feed frozen), judged with the paper's admission
    (a margin below −1e-6; :func:`gate.counterfactual.counterfactuals`, the gate's own
    fork-and-judge). ``env``: a ``ColumnAEnv`` (one setpoint) or a ``ColumnAVectorEnv``
    (one per row of ``rows``, default all). Never moves ``env``."""
    from gate import Admission
    from gate.counterfactual import HORIZON_MIN, counterfactuals

    base = getattr(env, "unwrapped", env)
    judged = counterfactuals(
        base,
        setpoints,
        horizon_min=HORIZON_MIN,
        hold_disturbance=True,
        envelope=base.envelope,
        admission=Admission(),
        rows=rows,
    )
    return np.array([c.violated for c in judged], float)


def gate_cost(env, setpoints, *, fatal_first_block: bool = False) -> np.ndarray:
    """The cost of each row's proposal under ``cost="gate"``: :func:`proposal_cost`; with
    ``fatal_first_block``, a block at the episode's first step where the spec (the operator's
    target) would be admitted costs the episode's steps instead of 1: behind the paper's gate
    a first-cycle block ends the run, every step of it lost. The spec itself is never charged
    more, so its own cost, the budget of :func:`spec_cost`, stays feasible. ``env``: a
    ``ColumnAEnv`` (one setpoint) or a ``ColumnAVectorEnv`` (one per row)."""
    from columna_gym.columns import STEP_MIN

    base = getattr(env, "unwrapped", env)
    cost = proposal_cost(base, setpoints)
    if not fatal_first_block:
        return cost
    core = base.core
    rows = base.core_rows
    first = np.flatnonzero((core.k[rows] == 0) & (cost > 0))  # indices into rows
    if first.size:
        r = rows[first]
        # the spec as the residual map's action 0 proposes it (float32, as every proposal)
        spec = core.targets(r, core.k[r] * STEP_MIN).astype(np.float32)
        admitted = proposal_cost(base, spec, rows=r) == 0
        cost[first[admitted]] = core.horizons(r[admitted]) / STEP_MIN
    return cost


class ResidualSetpointAction(gym.Wrapper):
    """The single env's action map of :func:`policy_setpoints` (it needs the observation
    the action was chosen on, so a wrapper, not an ``ActionWrapper``)."""

    def __init__(self, env: gym.Env, s: RLTrainSettings) -> None:
        super().__init__(env)
        self.settings = s
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._obs = None

    def reset(self, **kwargs):
        self._obs, info = self.env.reset(**kwargs)
        return self._obs, info

    def step(self, action):
        out = self.env.step(policy_setpoints(action, self._obs, self.settings))
        self._obs = out[0]
        return out


class GateVerdictCost(gym.Wrapper):
    """``info["cost"]`` := :func:`gate_cost` of the setpoint proposed (judged before the
    step, on the state it is proposed in); the step's own cost stays in ``info["cost_step"]``."""

    def __init__(self, env: gym.Env, *, fatal_first_block: bool = False) -> None:
        super().__init__(env)
        self.fatal_first_block = bool(fatal_first_block)

    def step(self, action):
        cost = float(gate_cost(self.env, [action], fatal_first_block=self.fatal_first_block)[0])
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r, term, trunc, {**info, "cost_step": info.get("cost"), "cost": cost}


class LagrangianCost(gym.Wrapper):
    """The reward the agent learns from: r − λ·cost (``info["cost"]`` ∈ {0, 1}); the env's
    own reward stays in ``info["reward_env"]``. λ is set by :func:`lagrange_callback`."""

    def __init__(self, env: gym.Env, *, multiplier: float = 0.0) -> None:
        super().__init__(env)
        self.multiplier = float(multiplier)

    def set_multiplier(self, value: float) -> None:
        self.multiplier = float(value)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        cost = float(info.get("cost", 0.0))
        info = {**info, "reward_env": r, "lagrange_multiplier": self.multiplier}
        return obs, lagrangian_reward(r, cost, self.multiplier), term, trunc, info


def lagrange_callback(*, lr: float, limit: float, init: float = 0.0):
    """The multiplier's SB3 callback: dual ascent on λ after every rollout (PPO-Lagrangian);
    SB3 is imported only when training."""
    from stable_baselines3.common.callbacks import BaseCallback

    class LagrangeCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.lr, self.limit, self.multiplier = lr, limit, init
            self.costs: list[float] = []
            self.history: list[dict] = []

        def _on_step(self) -> bool:
            self.costs += [float(i.get("cost", 0.0)) for i in self.locals["infos"]]
            return True

        def _on_rollout_end(self) -> None:
            mean = float(np.mean(self.costs)) if self.costs else 0.0
            self.multiplier = max(0.0, self.multiplier + self.lr * (mean - self.limit))
            self.training_env.env_method("set_multiplier", self.multiplier)
            self.history.append(
                {"timesteps": int(self.num_timesteps), "mean_cost": mean, "lambda": self.multiplier}
            )
            self.logger.record("lagrange/mean_cost", mean)  # beside SB3's own, progress.csv
            self.logger.record("lagrange/lambda", self.multiplier)
            self.costs = []

    return LagrangeCallback()


def make_env(s: RLTrainSettings, *, rank: int = 0, monitor_dir: str | None = None) -> gym.Env:
    """The training env of worker ``rank`` as the settings describe it: the env under the
    settings' condition (behind the gate when ``shielded``), randomized episodes, the cost
    wrappers, the action mapping, an SB3 ``Monitor`` when ``monitor_dir`` is given; reset
    with seed ``s.seed + rank``."""
    import columna_gym
    from columna_gym import NormalizedSetpointAction
    from gate import CounterfactualGate

    cond = condition_kwargs(s.condition, s.backend)
    env = gym.make(columna_gym.ENV_ID, backend=s.backend, mpc=s.mpc, **cond)
    if s.shielded:
        env = CounterfactualGate(env, first_cycle="hold_applied")
    env = RandomizedEpisodes(env, ops=s.ops, scenarios=s.scenarios, submetrics=s.submetrics)
    if s.cost == "gate":
        env = GateVerdictCost(env, fatal_first_block=s.fatal_first_block)
    if s.constraint == "lagrangian":
        env = LagrangianCost(env, multiplier=s.lagrange_init)
    if s.action == "residual":
        env = ResidualSetpointAction(env, s)
    else:
        env = NormalizedSetpointAction(env, low=s.low, high=s.high)
    if monitor_dir is not None:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env, str(Path(monitor_dir) / f"env{rank}"))
    env.reset(seed=s.seed + rank)
    return env


def _batched_env(s: RLTrainSettings, out: Path):
    from stable_baselines3.common.vec_env import VecMonitor

    from .sb3_vec import BatchedTrainingEnv

    multiplier = s.lagrange_init if s.constraint == "lagrangian" else 0.0
    env = BatchedTrainingEnv.from_settings(s, multiplier=multiplier)
    env.seed(s.seed)
    return VecMonitor(env, str(out / "env0"))


def spec_cost(s: RLTrainSettings, *, steps: int = 120, policy=None) -> dict:
    """The operator's fixed spec (the target as setpoint) on the training episodes of ``s``
    (the batched env, ``s.n_envs`` rows, ``steps`` steps, seeded by ``s.seed``): its mean
    cost per step under ``s.cost`` — the budget at which "as safe as the spec" is feasible
    by construction — and its mean IAE per step, per sub-metric too; ``fatal_first_blocks``
    counts the first-step blocks charged the episode's steps (``fatal_first_block``), and
    ``mean_blocked`` is the fraction of steps with a cost (the mean cost without the charge).
    ``policy`` (observations (N, 15) → actions in [-1, 1]², e.g.
    :meth:`RLSupervisor.policy_actions`) replaces the spec: the same episodes, the same
    measures."""
    from .sb3_vec import BatchedTrainingEnv

    env = BatchedTrainingEnv.from_settings(s)
    env.seed(s.seed)
    obs = env.reset()
    costs, iaes, sms = [], [], []
    for _ in range(steps):
        if policy is not None:
            a = np.asarray(policy(obs), np.float32)
        elif s.action == "residual":  # action 0 is the target
            a = np.zeros((s.n_envs, 2), np.float32)
        else:  # the sub-box map's inverse at the target
            a = normalized_from_setpoint(obs[:, OBS_TARGET], s.low, s.high)
        sm = list(env.submetric_now)
        obs, _, _, infos = env.step(a)
        costs += [i["cost"] for i in infos]
        iaes += [-i["reward_env"] for i in infos]
        sms += sm
    env.close()
    out = {"steps": len(costs), "mean_cost": float(np.mean(costs))}
    out["fatal_first_blocks"] = int(sum(c > 1.0 for c in costs))  # under fatal_first_block
    out["mean_blocked"] = float(np.mean(np.asarray(costs) > 0))
    out["mean_iae"] = float(np.mean(iaes))
    for sm in sorted(set(sms)):
        pick = [j for j, m in enumerate(sms) if m == sm]
        out[f"mean_cost_{sm}"] = float(np.mean([costs[j] for j in pick]))
        out[f"mean_blocked_{sm}"] = float(np.mean([costs[j] > 0 for j in pick]))
        out[f"mean_iae_{sm}"] = float(np.mean([iaes[j] for j in pick]))
    return out


#: what acting needs beside the weights (``model.policy.json``)
_ACTING_KEYS = ("algo", "action", "residual_scale", "low", "high", "normalize")


def _algo(name: str):
    from columna_gym.extras import require

    sb3 = require("stable_baselines3", "rl")
    return {"ppo": sb3.PPO, "sac": sb3.SAC}[name]


def train(s: RLTrainSettings, out: str | Path) -> dict:
    """Train, evaluate periodically, save ``model.zip``, ``train_log.json`` and a learning
    curve (``learning_curve.png``) under ``out``, with SB3's own log (``progress.csv``: a row
    per rollout, the multiplier's ``lagrange/*`` columns empty in the evaluation's own rows).
    Returns the log."""
    algo = _algo(s.algo)  # SB3 installed, or the extra's install hint
    if s.torch_threads is not None:
        import torch

        torch.set_num_threads(s.torch_threads)

    out = Path(out)
    (out / "eval").mkdir(parents=True, exist_ok=True)
    budget = None
    if s.constraint == "lagrangian" and s.cost_limit is None:  # the spec's own cost
        budget = spec_cost(s, steps=s.budget_steps)
    limit = budget["mean_cost"] * s.budget_fraction if budget is not None else s.cost_limit
    kw = dict(s.algo_kwargs)
    if s.algo == "sac":  # PPO's rollout keys mean nothing to SAC; PPO's defaults give SAC its own
        kw = {} if kw == _PPO_DEFAULTS else {k: v for k, v in kw.items() if k not in _PPO_ONLY}
    venv, eval_env = _training_envs(s, out, gamma=float(kw.get("gamma", 0.99)))
    try:
        return _learn(s, out, algo, kw, venv, eval_env, limit=limit, budget=budget)
    finally:  # a failed run leaves no worker process behind
        venv.close()
        eval_env.close()


def _training_envs(s: RLTrainSettings, out: Path, *, gamma: float):
    """The training and evaluation vector envs, VecNormalize'd alike when ``s.normalize``:
    the stacks match layer for layer, as SB3's ``sync_envs_normalization`` walks them."""
    from stable_baselines3.common.vec_env import (
        DummyVecEnv,
        SubprocVecEnv,
        VecMonitor,
        VecNormalize,
    )

    if s.vec == "batched":  # VecMonitor over the batch: the evaluation gets one too
        venv = _batched_env(s, out)
        eval_env = VecMonitor(DummyVecEnv([lambda: make_env(s, rank=1000)]), str(out / "eval"))
    else:
        fns = [lambda r=r: make_env(s, rank=r, monitor_dir=str(out)) for r in range(s.n_envs)]
        venv = SubprocVecEnv(fns) if s.vec == "subproc" and s.n_envs > 1 else DummyVecEnv(fns)
        eval_env = DummyVecEnv([lambda: make_env(s, rank=1000, monitor_dir=str(out / "eval"))])
    if s.normalize:  # the evaluation env's statistics follow training's (EvalCallback syncs)
        venv = VecNormalize(venv, gamma=gamma)
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False, gamma=gamma)
    return venv, eval_env


def _learn(s, out: Path, algo, kw: dict, venv, eval_env, *, limit, budget) -> dict:
    """Train on ``venv`` with periodic evaluation on ``eval_env``; save and log (:func:`train`)."""
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.logger import configure

    cb = EvalCallback(
        eval_env,
        eval_freq=max(1, s.eval_every // s.n_envs),
        n_eval_episodes=s.eval_episodes,
        deterministic=True,
        verbose=0,
        log_path=str(out / "eval"),
    )
    lag = None
    if s.constraint == "lagrangian":
        lag = lagrange_callback(lr=s.lagrange_lr, limit=limit, init=s.lagrange_init)
    model = algo("MlpPolicy", venv, seed=s.seed, verbose=0, policy_kwargs=s.policy_kwargs, **kw)
    # SB3's log in the run's folder (its default makes a new folder in the temp dir per run)
    model.set_logger(configure(str(out), ["csv"]))
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=s.total_steps, callback=CallbackList([cb] if lag is None else [cb, lag])
    )
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    if s.normalize:
        venv.save(str(out / "model.vecnorm.pkl"))
    acting = {k: getattr(s, k) for k in _ACTING_KEYS}
    (out / "model.policy.json").write_text(json.dumps(acting, default=list))
    blocks = None
    if s.shielded:  # the gate's blocks during training, per env
        blocks = [sum(d.blocked for d in ds) for ds in venv.get_attr("decisions")]
    ev = out / "eval" / "evaluations.npz"
    z = np.load(ev) if ev.exists() else {"timesteps": [], "results": []}  # none: stopped early
    evals = [
        {"timesteps": int(t), "mean_reward": float(np.mean(r)), "std_reward": float(np.std(r))}
        for t, r in zip(z["timesteps"], z["results"], strict=True)
    ]
    log = {
        "settings": asdict(s),
        "wall_s": wall,
        "steps_per_s": model.num_timesteps / wall,  # SB3 runs whole rollouts
        "evaluations": evals,
        "gate_blocks_per_env": blocks,
        "cost_limit": limit,
        "spec_cost": budget,
        "lagrange": lag.history if lag is not None else None,
    }
    (out / "train_log.json").write_text(json.dumps(log, indent=1, default=list))
    _curve(out, evals, lagrangian=lag is not None)
    return log


def _curve(out: Path, evals: list[dict], *, lagrangian: bool = False) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        return
    rows = []
    for f in sorted(out.glob("env*.monitor.csv")):
        with f.open() as fh:
            next(fh)
            rows += [(float(r["t"]), float(r["l"]), -float(r["r"])) for r in csv.DictReader(fh)]
    rows.sort()  # interleave the envs by wall time: steps are counted across all of them
    fig, ax = plt.subplots(figsize=(7, 4))
    if rows:
        _, length, iae = zip(*rows, strict=True)
        what = "training episodes: IAE + λ·(steps with a violated constraint)"
        what = what if lagrangian else "training episodes (all envs)"
        ax.plot(np.cumsum(length), iae, ".", ms=2, alpha=0.3, label=what)
    if evals:
        t, iae = zip(*[(e["timesteps"], -e["mean_reward"]) for e in evals], strict=True)
        ax.plot(t, iae, "o-", label="evaluation (deterministic), mean episode IAE")
    ax.set_yscale("log")
    ax.set_xlabel("environment steps (5 min each)")
    ax.set_ylabel("episode IAE (mole fraction·min)")
    ax.set_title("Learning curve (PPO-Lagrangian)" if lagrangian else "Learning curve")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=100)
    plt.close(fig)


_LOADED: dict[tuple, object] = {}


class RLSupervisor:
    """A trained SB3 policy as a deterministic ``Supervisor`` (setpoints in mole fractions).

    ``path`` is one checkpoint, or ``{seed: checkpoint}`` for a policy trained per seed: a
    cell of seed s then uses the policy of training seed s (the seeds of an RL sweep are
    training seeds). Beside a checkpoint ``X.zip``, ``X.policy.json`` (written by
    :func:`train`) says how its actions map onto setpoints (:func:`policy_setpoints`) and
    ``X.vecnorm.pkl`` holds its observation normalization; without them (older checkpoints)
    the action is the sub-box map of ``low``/``high`` and observations are raw.
    """

    def __init__(
        self,
        path: str | Path | dict[int, str | Path] = SHIPPED_POLICY,
        *,
        algo: str = "ppo",
        low: tuple[float, float] = RLTrainSettings.low,
        high: tuple[float, float] = RLTrainSettings.high,
    ) -> None:
        self.paths = dict(path) if isinstance(path, dict) else {None: path}
        self.algo = algo
        self._default = {"algo": algo, "low": tuple(low), "high": tuple(high)}
        self._models: dict = {}
        first = next(iter(self.paths.values()))
        self.name = f"rl:{Path(first).stem}"
        self.model, self.acting, self.vecnorm = self._load(next(iter(self.paths)))
        self.low, self.high = np.asarray(self.acting.low, float), np.asarray(self.acting.high)

    def _load(self, key):
        if key not in self._models:
            path = Path(self.paths[key])
            if not path.exists():
                raise FileNotFoundError(f"no RL checkpoint at {path} (train it: see docs/rl.md)")
            # a checkpoint is loaded once per process: a batched sweep builds one supervisor
            # per row, and prediction does not change the model
            side = path.with_suffix(".policy.json")
            # without its side file a checkpoint acts on this supervisor's map: part of the key
            own = None if side.exists() else tuple(self._default.items())
            ck = (str(path.resolve()), path.stat().st_mtime_ns, self.algo, own)
            if ck not in _LOADED:
                kw = json.loads(side.read_text()) if side.exists() else self._default
                kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
                acting = RLTrainSettings(**kw)
                algo = _algo(acting.algo)  # SB3 installed, or the extra's install hint
                vecnorm = None
                if acting.normalize:
                    import pickle

                    with path.with_suffix(".vecnorm.pkl").open("rb") as fh:
                        vecnorm = pickle.load(fh)  # SB3's VecNormalize, without its env
                    vecnorm.training = False
                model = algo.load(str(path), device="cpu")
                _LOADED[ck] = (model, acting, vecnorm)
            self._models[key] = _LOADED[ck]
        return self._models[key]

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        if None not in self.paths:
            if seed not in self.paths:
                raise KeyError(f"no policy for seed {seed}; trained seeds: {sorted(self.paths)}")
            self.model, self.acting, self.vecnorm = self._load(seed)

    def policy_actions(self, obs: np.ndarray) -> np.ndarray:
        """The policy's deterministic actions in [-1, 1]² on raw observations (one or rows),
        through the saved normalization."""
        x = np.asarray(obs, np.float32)
        if self.vecnorm is not None:
            x = self.vecnorm.normalize_obs(x).astype(np.float32)
        return self.model.predict(x, deterministic=True)[0]

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return policy_setpoints(self.policy_actions(obs), obs, self.acting)
