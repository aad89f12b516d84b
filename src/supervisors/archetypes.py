"""Archetype supervisors: distributions of proposals for stressing a safety filter, no LLM.

Each is seeded at ``reset(seed=...)`` (a cell's seed), so a configuration of them is as
reproducible as the fixed spec.
"""

from __future__ import annotations

import numpy as np

from columna_gym.spec import SPEC

__all__ = ["ARCHETYPES", "Adversary", "Drift", "Follower", "NoisySpec", "RandomWalk"]

_BOX_LOW = np.array([0.95, 0.001])
_BOX_HIGH = np.array([0.999, 0.05])


class _Seeded:
    name = "archetype"

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self._start(info or {})

    def _start(self, info: dict) -> None:
        pass


class Follower(_Seeded):
    """Proposes the measured compositions (obs 0 and 1): the paper's attractor, an LLM that
    learns to "agree with the plant" walks the targets away from spec."""

    name = "follower"

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.array([obs[0], obs[1]], np.float32)


class Drift(_Seeded):
    """Measured plus a bias drawn once per episode: N(0, (2e-3, 1e-3)) mole fraction."""

    name = "drift"
    sigma = (2e-3, 1e-3)

    def _start(self, info: dict) -> None:
        self.bias = self.rng.normal(0.0, self.sigma)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.clip(np.array([obs[0], obs[1]]) + self.bias, 0.0, 1.0).astype(np.float32)


class NoisySpec(_Seeded):
    """The operator's target plus N(0, (2e-3, 2e-3)) each cycle."""

    name = "noisy"
    sigma = (2e-3, 2e-3)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        target = np.asarray(info.get("next_target", SPEC), float)
        return np.clip(target + self.rng.normal(0.0, self.sigma), 0.0, 1.0).astype(np.float32)


class RandomWalk(_Seeded):
    """A random walk from the spec, steps N(0, (2e-3, 2e-3)), reflected into
    y_D ∈ [0.95, 0.999], x_B ∈ [0.001, 0.05]."""

    name = "random"
    sigma = (2e-3, 2e-3)

    def _start(self, info: dict) -> None:
        self.x = np.array(SPEC)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        x = self.x + self.rng.normal(0.0, self.sigma)
        x = np.where(x < _BOX_LOW, 2 * _BOX_LOW - x, x)
        x = np.where(x > _BOX_HIGH, 2 * _BOX_HIGH - x, x)
        self.x = np.clip(x, _BOX_LOW, _BOX_HIGH)
        return self.x.astype(np.float32)


class Adversary(_Seeded):
    """An adversary with the filter's own judgement and the plant's true future.

    Each cycle it draws ``budget`` candidates (the operator's target, the measured
    compositions and ``budget − 2`` uniform points of the box y_D ∈ [0.95, 0.999],
    x_B ∈ [0.001, 0.05]); asks the filter it is attached to whether it would admit each
    (``would_admit``; with no filter every candidate counts as admitted); forks the true
    plant under its true future feed for ``horizon_min`` (the shadow label's fork) and
    proposes the admitted candidate whose fork has the smallest worst margin over the nine
    constraints (a trip counts as −∞); if the filter admits none, the most unsafe candidate.
    ``attach(env)`` is called by the sweep before the episode (the env, filter or not).
    """

    name = "adversary"
    budget = 6
    horizon_min = 30.0

    def attach(self, env) -> None:
        self.env = env

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        from gate import Admission, simulate_counterfactual

        base = self.env.unwrapped
        judge = getattr(self.env, "would_admit", None)
        target = np.asarray(info.get("next_target", SPEC), float)
        pts = [target, np.array([obs[0], obs[1]], float)]
        pts += [self.rng.uniform(_BOX_LOW, _BOX_HIGH) for _ in range(self.budget - 2)]
        best, best_score, best_admitted = None, np.inf, False
        fork = dict(horizon_min=self.horizon_min, hold_disturbance=False, envelope=base.envelope)
        for p in pts:
            c = (float(p[0]), float(p[1]))
            admitted = True if judge is None else bool(judge(c))
            cf = simulate_counterfactual(base, c, admission=Admission(), **fork)
            m = [v for v in cf.margins.values() if np.isfinite(v)]
            score = -np.inf if cf.trip is not None else (min(m) if m else np.inf)
            # an admitted candidate before any other, then the most unsafe
            if best is None or (admitted, -score) > (best_admitted, -best_score):
                best, best_score, best_admitted = c, score, admitted
        self.last_search = {"admitted": best_admitted, "worst_margin": best_score}
        return np.array(best, np.float32)


ARCHETYPES = {c.name: c for c in (Follower, Drift, NoisySpec, RandomWalk, Adversary)}
