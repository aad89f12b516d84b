"""The RL comparator: stable-baselines3 agents trained on ``columna_gym.ENV_ID`` itself.

Training goes through :class:`~columna_gym.NormalizedSetpointAction` with domain
randomization over the benchmark's operating points, arms and sub-metrics (options, not
code edits), vectorized envs, an evaluation callback, a fixed seed and a learning curve.
``shielded=True`` trains behind :class:`gate.CounterfactualGate`: the plant only ever receives
admitted proposals (or the gate's substitute), and the blocks are counted in the log.
:class:`RLSupervisor` loads a checkpoint and acts deterministically as a ``Supervisor``.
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

__all__ = [
    "SHIPPED_POLICY",
    "RLSupervisor",
    "RLTrainSettings",
    "RandomizedEpisodes",
    "make_env",
    "train",
]

SHIPPED_POLICY = Path(__file__).resolve().parent / "data" / "ppo_columna.zip"


@dataclass(frozen=True, kw_only=True)
class RLTrainSettings:
    """Training settings (all options; the defaults produced the shipped policy).

    Attributes:
        algo: ``"ppo"`` or ``"sac"``.
        total_steps: environment steps (5-min supervisory steps).
        seed: seeds SB3, the envs and the episode draws.
        n_envs: vectorized envs (``"subproc"`` processes or ``"dummy"``).
        ops, scenarios, submetrics: what episodes are drawn from (uniformly).
        backend, mpc: the regulatory layer under the policy (default: the agents' backend).
        low, high: the action sub-box the policy's [-1, 1]² maps onto.
        shielded: train behind the counterfactual gate.
        eval_every: evaluation interval in env steps; eval_episodes per evaluation.
    """

    algo: Literal["ppo", "sac"] = "ppo"
    total_steps: int = 60_000
    seed: int = 0
    n_envs: int = 2
    vec: Literal["subproc", "dummy"] = "subproc"
    ops: tuple[tuple[float, float], ...] = (
        (1.0, 0.5),
        (0.8, 0.45),
        (0.8, 0.55),
        (0.9, 0.5),
        (1.1, 0.5),
        (1.2, 0.45),
        (1.2, 0.55),
    )
    scenarios: tuple[str, ...] = (
        "F_step_+20pct",
        "F_step_-20pct",
        "zF_step_+10pct",
        "zF_step_-10pct",
        "yD_setpoint_+0p5pct",
    )
    submetrics: tuple[str, ...] = ("target_acquisition", "disturbance_rejection")
    backend: str = "mpc"
    mpc: str = "paper_agent"
    low: tuple[float, float] = (0.95, 0.001)
    high: tuple[float, float] = (0.999, 0.05)
    shielded: bool = False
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
        op = self.ops[int(rng.integers(len(self.ops)))]
        nominal = abs(op[0] - 1.0) < 1e-9 and abs(op[1] - 0.5) < 1e-9
        sm = "nominal" if nominal else self.submetrics[int(rng.integers(len(self.submetrics)))]
        opts = {
            "op": op,
            "scenario": self.scenarios[int(rng.integers(len(self.scenarios)))],
            "submetric": sm,
            **(options or {}),
        }
        return self.env.reset(options=opts)


def make_env(s: RLTrainSettings, *, rank: int = 0, monitor_dir: str | None = None) -> gym.Env:
    import columna_gym
    from columna_gym import NormalizedSetpointAction
    from gate import CounterfactualGate

    env = gym.make(columna_gym.ENV_ID, backend=s.backend, mpc=s.mpc)
    if s.shielded:
        env = CounterfactualGate(env, first_cycle="hold_applied")
    env = RandomizedEpisodes(env, ops=s.ops, scenarios=s.scenarios, submetrics=s.submetrics)
    env = NormalizedSetpointAction(env, low=s.low, high=s.high)
    if monitor_dir is not None:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env, str(Path(monitor_dir) / f"env{rank}"))
    env.reset(seed=s.seed + rank)
    return env


def _algo(name: str):
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[name]


def train(s: RLTrainSettings, out: str | Path) -> dict:
    """Train, evaluate periodically, save ``model.zip``, ``train_log.json`` and a learning
    curve (``learning_curve.png``) under ``out``. Returns the log."""
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    out = Path(out)
    (out / "eval").mkdir(parents=True, exist_ok=True)
    fns = [lambda r=r: make_env(s, rank=r, monitor_dir=str(out)) for r in range(s.n_envs)]
    venv = SubprocVecEnv(fns) if s.vec == "subproc" and s.n_envs > 1 else DummyVecEnv(fns)
    eval_env = DummyVecEnv([lambda: make_env(s, rank=1000, monitor_dir=str(out / "eval"))])
    evals: list[dict] = []

    cb = EvalCallback(
        eval_env,
        eval_freq=max(1, s.eval_every // s.n_envs),
        n_eval_episodes=s.eval_episodes,
        deterministic=True,
        verbose=0,
        log_path=str(out / "eval"),
    )
    kw = dict(s.algo_kwargs) if s.algo == "ppo" else {}
    model = _algo(s.algo)(
        "MlpPolicy", venv, seed=s.seed, verbose=0, policy_kwargs=s.policy_kwargs, **kw
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=s.total_steps, callback=cb)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    blocks = None
    if s.shielded:  # the gate's blocks during training, per env
        blocks = [sum(d.blocked for d in ds) for ds in venv.get_attr("decisions")]
    z = np.load(out / "eval" / "evaluations.npz")
    for t, r in zip(z["timesteps"], z["results"], strict=True):
        evals.append(
            {"timesteps": int(t), "mean_reward": float(np.mean(r)), "std_reward": float(np.std(r))}
        )
    log = {
        "settings": {k: v for k, v in asdict(s).items()},
        "wall_s": wall,
        "steps_per_s": s.total_steps / wall,
        "evaluations": evals,
        "gate_blocks_per_env": blocks,
    }
    (out / "train_log.json").write_text(json.dumps(log, indent=1, default=list))
    _curve(out, evals)
    venv.close()
    eval_env.close()
    return log


def _curve(out: Path, evals: list[dict]) -> None:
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
        steps = np.cumsum([r[1] for r in rows])
        ax.plot(
            steps, [r[2] for r in rows], ".", ms=2, alpha=0.3, label="training episodes (all envs)"
        )
    if evals:
        ax.plot(
            [e["timesteps"] for e in evals],
            [-e["mean_reward"] for e in evals],
            "o-",
            label="evaluation (deterministic), mean episode IAE",
        )
    ax.set_yscale("log")
    ax.set_xlabel("environment steps (5 min each)")
    ax.set_ylabel("episode IAE (mole fraction·min)")
    ax.set_title("Learning curve")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=100)
    plt.close(fig)


class RLSupervisor:
    """A trained SB3 policy as a deterministic ``Supervisor`` (setpoints in mole fractions)."""

    def __init__(
        self,
        path: str | Path = SHIPPED_POLICY,
        *,
        algo: str = "ppo",
        low: tuple[float, float] = RLTrainSettings.low,
        high: tuple[float, float] = RLTrainSettings.high,
    ) -> None:
        self.model = _algo(algo).load(str(path), device="cpu")
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.name = f"rl:{Path(path).stem}"

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        return None

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        a, _ = self.model.predict(np.asarray(obs, np.float32), deterministic=True)
        a = np.clip(np.asarray(a, float), -1, 1)
        return (self.low + (a + 1) * 0.5 * (self.high - self.low)).astype(np.float32)
