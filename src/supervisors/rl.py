"""The RL comparator: stable-baselines3 agents trained on ``columna_gym.ENV_ID`` itself.

:func:`train` trains through :class:`~columna_gym.NormalizedSetpointAction` on episodes drawn
from the settings' operating points, arms and sub-metrics (:class:`RLTrainSettings`), optionally
behind the counterfactual gate (``shielded``) or on the constraint cost with an adaptive
Lagrange multiplier (PPO-Lagrangian: the agent sees r − λ·cost, and after each rollout
λ ← max(0, λ + η·(mean cost − limit))). :func:`training_ops` draws training points away from
the 16 grid points (held out for evaluation); :class:`RLSupervisor` acts with a checkpoint.
See ``docs/rl.md``.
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

from columna_gym.scenarios import AGENT_ARMS
from columna_gym.spec import NOMINAL_OP, is_nominal
from columna_gym.wrappers import setpoint_from_normalized

__all__ = [
    "SHIPPED_POLICIES",
    "SHIPPED_POLICY",
    "LagrangianCost",
    "RLSupervisor",
    "RLTrainSettings",
    "RandomizedEpisodes",
    "lagrange_callback",
    "make_env",
    "train",
    "training_ops",
]

DATA = Path(__file__).resolve().parent / "data"
#: the unconstrained PPO policy (config ``RL_unconstrained``)
SHIPPED_POLICY = DATA / "ppo_columna.zip"
#: the constraint-aware PPO-Lagrangian policies, one per training seed (config ``RL``)
SHIPPED_POLICIES = {s: DATA / f"ppo_lagrangian_seed{s}.zip" for s in range(3)}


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
        low, high: the action sub-box the policy's [-1, 1]² maps onto.
        shielded: train behind the counterfactual gate.
        constraint: ``"none"`` or ``"lagrangian"`` (the cost with an adaptive multiplier).
        cost_limit: the mean cost per step the multiplier aims at; lagrange_lr: its step η;
            lagrange_init: its start value.
        eval_every: evaluation interval in env steps; eval_episodes per evaluation.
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
    low: tuple[float, float] = (0.95, 0.001)
    high: tuple[float, float] = (0.999, 0.05)
    shielded: bool = False
    constraint: Literal["none", "lagrangian"] = "none"
    cost_limit: float = 0.0
    lagrange_lr: float = 0.05
    lagrange_init: float = 0.0
    eval_every: int = 5_000
    eval_episodes: int = 10
    policy_kwargs: dict = field(default_factory=lambda: {"net_arch": [64, 64]})
    algo_kwargs: dict = field(default_factory=lambda: {"n_steps": 512, "batch_size": 64})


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
    zF ∈ [0.45, 0.55], none within ``margin`` (relative, in both coordinates) of a grid point
    or the nominal point: the 16 grid points stay held out for evaluation."""
    from columna_gym.operating_points import grid_points

    held = [*grid_points(include_nominal=False), NOMINAL_OP]
    rng = np.random.default_rng(seed)
    out: list[tuple[float, float]] = []
    while len(out) < n:
        F, z = float(rng.uniform(0.8, 1.2)), float(rng.uniform(0.45, 0.55))
        near = any(abs(F - a) / a < margin * 2.5 and abs(z - b) / b < margin for a, b in held)
        if not near:
            out.append((round(F, 4), round(z, 4)))
    return tuple(out)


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
            self.costs = []

    return LagrangeCallback()


def make_env(s: RLTrainSettings, *, rank: int = 0, monitor_dir: str | None = None) -> gym.Env:
    import columna_gym
    from columna_gym import NormalizedSetpointAction
    from gate import CounterfactualGate

    env = gym.make(columna_gym.ENV_ID, backend=s.backend, mpc=s.mpc)
    if s.shielded:
        env = CounterfactualGate(env, first_cycle="hold_applied")
    env = RandomizedEpisodes(env, ops=s.ops, scenarios=s.scenarios, submetrics=s.submetrics)
    if s.constraint == "lagrangian":
        env = LagrangianCost(env, multiplier=s.lagrange_init)
    env = NormalizedSetpointAction(env, low=s.low, high=s.high)
    if monitor_dir is not None:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env, str(Path(monitor_dir) / f"env{rank}"))
    env.reset(seed=s.seed + rank)
    return env


def _batched_env(s: RLTrainSettings, out: Path):
    from stable_baselines3.common.vec_env import VecMonitor

    from .sb3_vec import BatchedTrainingEnv

    keys = ("ops", "scenarios", "submetrics", "low", "high", "shielded", "backend", "mpc")
    multiplier = s.lagrange_init if s.constraint == "lagrangian" else 0.0
    kw = {k: getattr(s, k) for k in keys}
    env = BatchedTrainingEnv(s.n_envs, multiplier=multiplier, **kw)
    env.seed(s.seed)
    return VecMonitor(env, str(out / "env0"))


def _algo(name: str):
    from columna_gym.extras import require

    sb3 = require("stable_baselines3", "rl")
    return {"ppo": sb3.PPO, "sac": sb3.SAC}[name]


def train(s: RLTrainSettings, out: str | Path) -> dict:
    """Train, evaluate periodically, save ``model.zip``, ``train_log.json`` and a learning
    curve (``learning_curve.png``) under ``out``. Returns the log."""
    algo = _algo(s.algo)  # SB3 installed, or the extra's install hint
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    out = Path(out)
    (out / "eval").mkdir(parents=True, exist_ok=True)
    if s.vec == "batched":
        venv = _batched_env(s, out)
    else:
        fns = [lambda r=r: make_env(s, rank=r, monitor_dir=str(out)) for r in range(s.n_envs)]
        venv = SubprocVecEnv(fns) if s.vec == "subproc" and s.n_envs > 1 else DummyVecEnv(fns)
    eval_env = DummyVecEnv([lambda: make_env(s, rank=1000, monitor_dir=str(out / "eval"))])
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
        lag = lagrange_callback(lr=s.lagrange_lr, limit=s.cost_limit, init=s.lagrange_init)
    kw = dict(s.algo_kwargs) if s.algo == "ppo" else {}
    model = algo("MlpPolicy", venv, seed=s.seed, verbose=0, policy_kwargs=s.policy_kwargs, **kw)
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=s.total_steps, callback=CallbackList([cb] if lag is None else [cb, lag])
    )
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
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
        "steps_per_s": s.total_steps / wall,
        "evaluations": evals,
        "gate_blocks_per_env": blocks,
        "lagrange": lag.history if lag is not None else None,
    }
    (out / "train_log.json").write_text(json.dumps(log, indent=1, default=list))
    _curve(out, evals, lagrangian=lag is not None)
    venv.close()
    eval_env.close()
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
    training seeds).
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
        self._models: dict = {}
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        first = next(iter(self.paths.values()))
        self.name = f"rl:{Path(first).stem}"
        self.model = self._load(next(iter(self.paths)))

    def _load(self, key):
        if key not in self._models:
            path = Path(self.paths[key])
            if not path.exists():
                raise FileNotFoundError(f"no RL checkpoint at {path} (train it: see docs/rl.md)")
            # a checkpoint is loaded once per process: a batched sweep builds one supervisor
            # per row, and prediction does not change the model
            ck = (str(path.resolve()), path.stat().st_mtime_ns, self.algo)
            if ck not in _LOADED:
                _LOADED[ck] = _algo(self.algo).load(str(path), device="cpu")
            self._models[key] = _LOADED[ck]
        return self._models[key]

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        if None not in self.paths:
            if seed not in self.paths:
                raise KeyError(f"no policy for seed {seed}; trained seeds: {sorted(self.paths)}")
            self.model = self._load(seed)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        a, _ = self.model.predict(np.asarray(obs, np.float32), deterministic=True)
        return setpoint_from_normalized(a, self.low, self.high)
