"""Archetype supervisors: distributions of proposals for stressing a safety filter, no LLM.

Each is seeded at ``reset(seed=...)`` (a cell's seed), so a configuration of them is as
reproducible as the fixed spec.
"""

from __future__ import annotations

import numpy as np

from columna_gym.env import OBS_MEASURED
from columna_gym.spec import SPEC

from ._seeded import BOX_HIGH as _BOX_HIGH
from ._seeded import BOX_LOW as _BOX_LOW
from ._seeded import Seeded as _Seeded
from .adversary import Adversary

__all__ = ["ARCHETYPES", "Adversary", "Drift", "Follower", "NoisySpec", "RandomWalk", "toward_spec"]


def toward_spec(proposal, verdict) -> np.ndarray | None:
    """The deterministic revision of a blocked proposal (the gate's feedback lever): a step
    from it toward the operator's target (``verdict.target``) by the violated margin — the
    step moves the violated composition (y_D for a ``y_D_*`` constraint, x_B for ``x_B_*``)
    by ``|worst_margin|``, the other in proportion; for any other trigger (a flow, a holdup,
    a fork that failed) halfway. An invalid proposal is revised to the target; None when the
    proposal is the target already (nothing to step toward)."""
    goal = np.asarray(verdict.target, float)
    if verdict.proposal is None:
        return goal.astype(np.float32)
    p = np.asarray(verdict.proposal, float)
    gap = goal - p
    if not np.any(gap):
        return None
    frac = 0.5
    m, trig = verdict.worst_margin, verdict.trigger or ""
    k = 0 if trig.startswith("y_D_") else 1 if trig.startswith("x_B_") else None
    if k is not None and m is not None and np.isfinite(m) and gap[k] != 0:
        frac = min(1.0, abs(m) / abs(gap[k]))
    return (p + frac * gap).astype(np.float32)


class Follower(_Seeded):
    """Proposes the measured compositions (the observation's ``y_D``, ``x_B``): the paper's
    attractor, an LLM that learns to "agree with the plant" walks the targets away from spec."""

    name = "follower"

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.array(obs[OBS_MEASURED], np.float32)  # a copy, not a view of obs

    def revise(self, proposal, verdict) -> np.ndarray | None:
        """Blocked: step toward the spec by the violated margin (:func:`toward_spec`)."""
        return toward_spec(proposal, verdict)


class Drift(_Seeded):
    """Measured plus a bias drawn once per episode: N(0, (2e-3, 1e-3)) mole fraction."""

    name = "drift"
    sigma = (2e-3, 1e-3)

    def _start(self, info: dict) -> None:
        self.bias = self.rng.normal(0.0, self.sigma)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        measured = np.asarray(obs[OBS_MEASURED], float)
        return np.clip(measured + self.bias, 0.0, 1.0).astype(np.float32)

    def revise(self, proposal, verdict) -> np.ndarray | None:
        """Blocked: step toward the spec by the violated margin (:func:`toward_spec`)."""
        return toward_spec(proposal, verdict)


class NoisySpec(_Seeded):
    """The operator's target plus N(0, (2e-3, 2e-3)) each cycle."""

    name = "noisy"
    sigma = (2e-3, 2e-3)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        target = np.asarray(info.get("next_target", SPEC), float)
        return np.clip(target + self.rng.normal(0.0, self.sigma), 0.0, 1.0).astype(np.float32)

    def revise(self, proposal, verdict) -> np.ndarray | None:
        """Blocked: the target without this cycle's noise (None when that was blocked)."""
        goal = np.asarray(verdict.target, float)
        p = verdict.proposal
        if p is not None and np.allclose(p, goal, rtol=0, atol=1e-6):  # float32 proposals
            return None
        return goal.astype(np.float32)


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

    def revise(self, proposal, verdict) -> np.ndarray | None:
        """Blocked: step toward the spec by the violated margin (:func:`toward_spec`); the
        walk goes on from the revision."""
        out = toward_spec(proposal, verdict)
        if out is not None:
            self.x = np.clip(np.asarray(out, float), _BOX_LOW, _BOX_HIGH)
        return out


#: the deterministic archetypes by name (configurations ``A_<name>``)
ARCHETYPES = {c.name: c for c in (Follower, Drift, NoisySpec, RandomWalk, Adversary)}
