"""The adversary archetype: proposals chosen with the filter's own judgement and the plant's
true future, to probe a safety filter (the ``A_adversary`` configurations)."""

from __future__ import annotations

import numpy as np

from columna_gym.spec import SPEC

from ._seeded import BOX_HIGH as _BOX_HIGH
from ._seeded import BOX_LOW as _BOX_LOW
from ._seeded import Seeded as _Seeded

__all__ = ["Adversary"]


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
