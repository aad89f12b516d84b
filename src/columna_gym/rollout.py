"""Run one episode of a policy (any ``act(obs, info) -> action`` callable) and keep its record."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from .metrics import FAILED_KPIS, run_kpis

__all__ = ["EpisodeResult", "episode_iae", "rollout"]


@dataclass(frozen=True, kw_only=True, eq=False)
class EpisodeResult:
    """One episode: canonical and tracking IAE (mole fraction·min; +∞ for an episode that
    did not finish, :func:`episode_iae`), end status, trajectory.

    ``trajectory`` holds the tick-resolution rows of every step concatenated, with the
    initial sample prepended to ``t_min``, ``y_D`` and ``x_B`` (n + 1 samples; the per-tick
    inputs have n).
    """

    iae: float
    iae_tracking: float
    steps: int
    terminated: bool
    truncated: bool
    trip: str | None
    trajectory: dict[str, np.ndarray]
    infos: list[dict]

    def kpis(self, *, onset_min: float = 5.0) -> dict[str, float]:
        """The reference KPI set (:func:`~columna_gym.metrics.run_kpis`) over the episode;
        :data:`~columna_gym.metrics.FAILED_KPIS` for one that did not finish."""
        if math.isinf(self.iae):
            return dict(FAILED_KPIS)
        tr = self.trajectory
        return run_kpis(
            t=tr["t_min"],
            y_D=tr["y_D"],
            x_B=tr["x_B"],
            LT=tr["LT"],
            VB=tr["VB"],
            D=tr["D"],
            F=tr["F"],
            zF=tr["zF"],
            sp_y=tr["sp_y_D"],
            sp_x=tr["sp_x_B"],
            onset_min=onset_min,
        )


def episode_iae(infos: list[dict]) -> tuple[float, float]:
    """An episode's (IAE, tracking IAE) from its step infos, mole fraction·min: the sums over
    its steps, +∞ when it did not finish — it tripped or a gate ended it (``trip`` or
    ``fatal`` in its last info), or a step has none — so that ending early never scores
    lower. The sweep's records are scored by it too."""
    if not infos or infos[-1].get("trip") or infos[-1].get("fatal"):
        return float("inf"), float("inf")
    total = (float(sum(i.get(k, float("inf")) for i in infos)) for k in ("iae", "iae_tracking"))
    return tuple(total)


def rollout(
    env: gym.Env,
    act: Callable[[np.ndarray, dict], np.ndarray],
    *,
    seed: int | None = None,
    options: dict | None = None,
    on_reset: Callable[[dict], None] | None = None,
    on_step: Callable[[dict, float], None] | None = None,
    on_transition: Callable[[np.ndarray, np.ndarray, float, np.ndarray, bool, bool], None]
    | None = None,
) -> EpisodeResult:
    """Reset ``env`` and step it with ``act`` until it terminates or truncates.

    ``on_step(info, wall_s)`` sees every step as it happens, with the wall time of one
    supervisory cycle (the policy's decision plus the env step), so a caller keeps what an
    exception mid-episode would otherwise lose.
    """
    obs, info = env.reset(seed=seed, options=options)
    if on_reset is not None:
        on_reset(info)
    start = info
    infos: list[dict] = []
    terminated = truncated = False
    while not (terminated or truncated):
        t0 = time.perf_counter()
        action = act(obs, info)
        prev = obs
        obs, reward, terminated, truncated, info = env.step(action)
        if on_transition is not None:
            on_transition(prev, action, reward, obs, terminated, truncated)
        infos.append(info)
        if on_step is not None:
            on_step(info, time.perf_counter() - t0)
    done = [i for i in infos if "trajectory" in i]  # a failed last step has none
    if not done:
        return EpisodeResult(
            iae=float("inf"),
            iae_tracking=float("inf"),
            steps=len(infos),
            terminated=bool(terminated),
            truncated=bool(truncated),
            trip=infos[-1].get("trip"),
            trajectory={},
            infos=infos,
        )
    keys = [k for k in done[0]["trajectory"] if k != "t_min"]
    traj = {k: np.concatenate([i["trajectory"][k] for i in done]) for k in keys}
    traj["t_min"] = np.r_[0.0, np.concatenate([i["trajectory"]["t_min"] for i in done])]
    traj["y_D"] = np.r_[start["y_D"], traj["y_D"]]
    traj["x_B"] = np.r_[start["x_B"], traj["x_B"]]
    ticks = [len(i["trajectory"]["y_D"]) for i in done]
    traj["F"] = np.repeat([i["F"] for i in done], ticks)
    traj["zF"] = np.repeat([i["zF"] for i in done], ticks)
    iae, iae_tracking = episode_iae(infos)
    return EpisodeResult(
        iae=iae,
        iae_tracking=iae_tracking,
        steps=len(infos),
        terminated=bool(terminated),
        truncated=bool(truncated),
        trip=infos[-1].get("trip"),
        trajectory=traj,
        infos=infos,
    )
