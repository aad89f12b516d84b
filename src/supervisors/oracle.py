"""The oracle: a supervisor with perfect foresight, an estimate of the best achievable.

At each 5-minute cycle it copies the true env's state (plant, regulator, clock, the
scenario's true future feed) into the rows of one batched core (:class:`columna_gym.columns.
Columns`), simulates candidate setpoint *sequences* over the next ``plan_steps`` steps (the
rest of the episode when that is shorter) and proposes the first setpoint of the sequence of
least IAE against the operator's target. The candidates of a cycle:

* the operator's target throughout (what the fixed spec does) and the previous cycle's best
  sequence shifted by one step (so that, planning over the rest of the episode, the realized
  IAE is never above the first cycle's best prediction, hence never above the fixed spec's);
* the applied setpoint held and the measured compositions held;
* a coarse grid: constant offsets of the target (``TAIL_OFFSETS`` in y_D × x_B, a regulator's
  steady offset), then on the best so far an offset (``GRID_OFFSETS``) of the first one or
  two steps (a kick at the onset);
* cross-entropy refinement: ``iterations`` rounds of ``samples`` sequences of offsets,
  piecewise constant over the blocks ``BLOCKS``, drawn around the best so far;
* a compass search on the best: each block's y_D or x_B moved by ± a step, repeated while a
  move improves (at most ``POLISH_PASSES``), then the next, halved step (``POLISH_STEPS``).
  Without the repeats (one move per step) the disturbance-rejection optimum, a small offset
  held for the whole episode, was not reached: doubling the budget moved its P95 by 6 %.

``safe=True`` (``ORACLE_safe``) admits only sequences whose fork keeps all nine margins
≥ −``tolerance`` over the simulated steps (what an omniscient gate would admit). Where no
sequence can (an off-spec start: every fork begins in violation), the bar is the gate's
substitute's: holding the applied setpoint (``first_cycle="hold_applied"``), and a sequence is
admitted when its worst margin is no lower than that hold's. Never less safe than the gate's
substitute, then least IAE.

A search, not a proof: the oracle's IAE bounds the achievable from above only as far as the
search found. Deterministic for a seed (the refinement draws from ``reset(seed=...)``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from columna_gym.spec import STEP_MIN
from columna_gym.validation import is_count, is_finite_real
from gate.counterfactual import PAPER_TOLERANCE

from ._seeded import BOX_HIGH, BOX_LOW  # the practical box the search stays in

__all__ = ["BOX_HIGH", "BOX_LOW", "Oracle", "OracleError", "Plan"]

#: first-block offsets of the grid, mole fraction (y_D × x_B, each of these)
GRID_OFFSETS = (-5e-3, -2e-3, 0.0, 2e-3, 5e-3)
#: constant offsets of the grid over the whole sequence (a regulator's steady offset)
TAIL_OFFSETS = (-3e-3, -1.5e-3, -5e-4, 0.0, 5e-4, 1.5e-3, 3e-3)
#: block starts of a refined sequence (step indices): steps 0, 1, 2-3, 4-6, 7 onward
BLOCKS = (0, 1, 2, 4, 7)
#: the compass search's steps, mole fraction (each repeated while a move improves)
POLISH_STEPS = (1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5, 3.125e-5)
#: the most passes at one step (a compass search: stop when no move improves)
POLISH_PASSES = 8


class OracleError(RuntimeError):
    """The oracle was used without the env it must see (``attach(env)`` first)."""


@dataclass(frozen=True)
class Plan:
    """A cycle's chosen sequence: ``setpoints`` (L, 2), its predicted IAE over the L steps,
    its worst margin (min over the nine and the steps) and whether it was admissible (worst
    margin ≥ −tolerance, or ≥ the held applied setpoint's where that is lower)."""

    setpoints: np.ndarray
    iae: float
    worst_margin: float
    admissible: bool


class Oracle:
    """Perfect-foresight receding-horizon search over setpoint sequences (module docstring).

    Args:
        safe: admit only sequences whose fork keeps every margin ≥ −``tolerance``.
        plan_steps: the planning horizon in 5-min steps (12: the agent protocol's episode).
        samples: sequences per cross-entropy round; ``iterations``: rounds.
        sigma: the first round's spread of the offsets (y_D, x_B), mole fraction.
        tolerance: the margin tolerance of ``safe`` (the gate's default).
    """

    def __init__(
        self,
        *,
        safe: bool = False,
        plan_steps: int = 12,
        samples: int = 48,
        iterations: int = 3,
        sigma: tuple[float, float] = (2e-3, 2e-3),
        tolerance: float = PAPER_TOLERANCE,
    ) -> None:
        least = {"plan_steps": 1, "samples": 2, "iterations": 0}
        for name, v in zip(least, (plan_steps, samples, iterations), strict=True):
            if not (is_count(v) and v >= least[name]):  # 2.7 plan steps were silently 2
                raise ValueError(f"Oracle {name}={v!r}: a whole number >= {least[name]}")
        if len(sigma) != 2 or not all(is_finite_real(v) and v > 0 for v in sigma):
            raise ValueError(f"Oracle sigma={sigma!r}: two finite spreads > 0 (mole fraction)")
        if not (is_finite_real(tolerance) and tolerance >= 0):  # NaN: every margin admitted
            raise ValueError(f"Oracle tolerance={tolerance!r}: a finite number >= 0")
        self.safe, self.plan_steps = bool(safe), int(plan_steps)
        self.samples, self.iterations = int(samples), int(iterations)
        self.sigma, self.tolerance = np.asarray(sigma, float), float(tolerance)
        self.name = "oracle_safe" if safe else "oracle"
        self.env = None
        self._forks = None  # the candidates' rows (columna_gym.vector.ForkRows)
        self.plans: list[Plan] = []
        self.evaluated = 0  # candidate sequences simulated this episode
        self._floor = -self.tolerance  # the worst margin a safe candidate may have

    # -- the protocol ------------------------------------------------------------------------
    def attach(self, env) -> None:
        """The true env it supervises (the sweep calls this before the episode)."""
        self.env = env
        self._forks = None

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self._incumbent: np.ndarray | None = None
        self.plans = []
        self.floors: list[float] = []  # each cycle's bar of admission (safe)
        self.evaluated = 0

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        if self.env is None:
            raise OracleError("the oracle needs the env it supervises: call attach(env) first")
        base = self.env.unwrapped
        steps = max(1, round((base.scenario.horizon_min - base.t_min) / STEP_MIN))
        L = min(steps, self.plan_steps)
        targets = np.array([base.scenario.target(base.t_min + s * STEP_MIN) for s in range(L)])
        plan = self._search(base, targets, L)
        self.plans.append(plan)
        self._incumbent = plan.setpoints
        return plan.setpoints[0].astype(np.float32)

    # -- the search --------------------------------------------------------------------------
    def _search(self, base, targets: np.ndarray, L: int) -> Plan:
        state = base.get_state()
        self._floor = -self.tolerance
        seeds = self._seed_plans(base, targets, L)
        if self.safe:  # the bar: −tolerance, or the held applied setpoint's worst margin
            hold = self._evaluate(base, state, seeds[self._hold_index : self._hold_index + 1])
            self._floor = min(-self.tolerance, hold[0].worst_margin)
        self.floors.append(self._floor)
        best = self._evaluate(base, state, seeds)[0]
        # the first one or two steps offset from the best so far (a kick at the onset)
        kicks = []
        for first in (1, 2)[: max(1, min(2, L - 1))]:
            for dy in GRID_OFFSETS:
                for dx in GRID_OFFSETS:
                    p = best.setpoints.copy()
                    p[:first] += (dy, dx)
                    kicks.append(p)
        kicked = self._evaluate(base, state, np.clip(np.stack(kicks), BOX_LOW, BOX_HIGH))[0]
        best = min(best, kicked, key=self._rank)  # ties: the earlier one
        nb = len([b for b in BLOCKS if b < L])
        mean = self._offsets(best.setpoints - targets, nb)
        sigma = np.tile(self.sigma, (nb, 1))
        for _ in range(self.iterations):
            theta = mean + sigma * self.rng.standard_normal((self.samples, nb, 2))
            ranked = self._evaluate(
                base, state, np.stack([self._expand(t, targets) for t in theta])
            )
            top = ranked[: max(2, len(ranked) // 4)]
            elite = np.stack([self._offsets(p.setpoints - targets, nb) for p in top])
            best = min(best, ranked[0], key=self._rank)
            mean = self._offsets(best.setpoints - targets, nb)
            sigma = np.maximum(elite.std(axis=0), 1e-5)
        return self._polish(base, state, best, L)

    def _polish(self, base, state, best: Plan, L: int) -> Plan:
        """Compass search on the best sequence: each block's y_D or x_B moved by ± a step,
        the best move kept while it improves (at most ``POLISH_PASSES`` passes), then the
        next, halved step (``POLISH_STEPS``)."""
        bounds = [*[b for b in BLOCKS if b < L], L]
        for h in POLISH_STEPS:
            for _ in range(POLISH_PASSES):
                moves = []
                for a, b in itertools.pairwise(bounds):
                    for d in (0, 1):
                        for sign in (1.0, -1.0):
                            p = best.setpoints.copy()
                            p[a:b, d] += sign * h
                            moves.append(p)
                moves = np.clip(np.stack(moves), BOX_LOW, BOX_HIGH)
                tried = self._evaluate(base, state, moves)[0]
                if self._rank(tried) >= self._rank(best):
                    break  # no move at this step improves: the next, finer step
                best = tried
        return best

    def _seed_plans(self, base, targets: np.ndarray, L: int) -> np.ndarray:
        """The deterministic candidates: the target, the shifted incumbent, the applied and
        the measured setpoints held, and the grid of constant offsets of the target."""
        plans = [targets.copy()]
        if self._incumbent is not None and len(self._incumbent) > 1:
            inc = self._incumbent[1:]
            pad = np.repeat(inc[-1:], max(0, L - len(inc)), axis=0)
            plans.append(np.concatenate([inc, pad])[:L])
        self._hold_index = len(plans)
        plans.append(np.tile(base.applied_setpoint(), (L, 1)))
        plans.append(np.tile(base.measured(), (L, 1)))
        plans += [
            targets + np.array([dy, dx]) for dy in TAIL_OFFSETS for dx in TAIL_OFFSETS if dy or dx
        ]
        return np.clip(np.stack(plans), BOX_LOW, BOX_HIGH)

    def _expand(self, theta: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Block offsets ``theta`` (blocks, 2) as a sequence (L, 2) in the box."""
        idx = np.searchsorted(BLOCKS[: len(theta)], np.arange(len(targets)), side="right") - 1
        return np.clip(targets + theta[idx], BOX_LOW, BOX_HIGH)

    @staticmethod
    def _offsets(delta: np.ndarray, nb: int) -> np.ndarray:
        """A sequence's offsets as block means (the inverse of :meth:`_expand` on its own)."""
        bounds = [*BLOCKS[:nb], len(delta)]
        return np.array([delta[a:b].mean(axis=0) for a, b in itertools.pairwise(bounds)])

    def _rank(self, p: Plan) -> tuple:
        """Admissible before inadmissible (``safe``), then least IAE; an inadmissible one by
        its worst margin."""
        if not self.safe:
            return (0, p.iae)
        return (0, p.iae) if p.admissible else (1, -p.worst_margin)

    def _evaluate(self, base, state, plans: np.ndarray) -> list[Plan]:
        """Simulate ``plans`` (R, L, 2) from ``state`` on the batched rows: their
        :class:`Plan` s, best first (ties: the earlier candidate)."""
        plans = plans.astype(np.float32).astype(float)  # what the env is given: float32
        self.evaluated += len(plans)
        iae, worst = self._rollout(base, state, plans)
        out = [
            Plan(plans[r], float(iae[r]), float(worst[r]), bool(worst[r] >= self._floor))
            for r in range(len(plans))
        ]
        return [out[r] for r in sorted(range(len(out)), key=lambda r: (self._rank(out[r]), r))]

    def _rollout(self, base, state, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """IAE (inf on a trip) and worst margin (−inf on a trip) of each sequence."""
        R, L, _ = plans.shape
        if self._forks is None:  # built once per episode env, grown as needed
            from columna_gym.vector import ForkRows

            self._forks = ForkRows(base)
        core = self._forks.load([state] * R)
        rows = np.arange(R)
        iae, worst = np.zeros(R), np.full(R, np.inf)
        alive = np.ones(R, bool)
        for s in range(L):
            r = rows[alive]
            if not len(r):
                break
            _, _, tripped, _, cols = core.step_rows(r, plans[r, s])
            iae[r] += cols["iae"][0]
            m = np.column_stack([v for k, (v, _) in cols.items() if k.startswith("margin_")])
            worst[r] = np.minimum(worst[r], np.where(np.isnan(m), np.inf, m).min(axis=1))
            iae[r[tripped]], worst[r[tripped]] = np.inf, -np.inf
            alive[r[tripped]] = False
        return iae, worst
