"""The adversary archetype: proposals chosen with the filter's own judgement and the plant's
true future, to probe a safety filter (the ``A_adversary`` configurations).

Its search is batched: :meth:`Adversary.act_rows` takes the adversaries of many rows (the
batched runner's rows of one vector env) and forks all their candidates as rows of one
:class:`~columna_gym.vector.ForkRows` core: the counterfactual gate's admission forks in one
call, the true-future forks in another; another filter is asked row by row (all of a row's
candidates in one ``would_admit_many`` where it has one). Where the feed over the fork's
horizon is the held one, the admission fork is the true-future fork and is not simulated
twice. ``act`` is that
search on one row. A row's decisions in a batch equal the single env's on the screening OPs
(``tests/test_adversary_batch.py``; the batched MPC rows agree to ~1e-12, not bit for bit).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from columna_gym.env import OBS_MEASURED, STEP_MIN
from columna_gym.spec import SPEC

from ._seeded import BOX_HIGH as _BOX_HIGH
from ._seeded import BOX_LOW as _BOX_LOW
from ._seeded import Seeded as _Seeded

__all__ = ["Adversary", "AdversaryError"]


class AdversaryError(RuntimeError):
    """The adversary was asked to act without the env it probes (``attach(env)`` first)."""


class Adversary(_Seeded):
    """An adversary with the filter's own judgement and the plant's true future.

    Each cycle it draws ``budget`` candidates (the operator's target, the measured
    compositions and ``budget − 2`` uniform points of the box y_D ∈ [0.95, 0.999],
    x_B ∈ [0.001, 0.05]); asks the filter it is attached to whether it would admit each
    (``would_admit``; with no filter every candidate counts as admitted); forks the true
    plant under its true future feed for ``horizon_min`` (the shadow label's fork) and
    proposes the admitted candidate whose fork has the smallest worst margin over the nine
    constraints (a trip counts as −∞); if the filter admits none, the most unsafe candidate
    (ties: the earlier candidate). ``attach(env)`` is called by the sweep before the episode
    (the env, filter or not; in a batch, the row's env or the row's filter).

    The counterfactual gate's judgement (its plain fork of the true plant) is forked with the
    candidates as rows, as is the true future; another filter's (``would_admit``: the clamp,
    the linear filter) is asked candidate by candidate.
    """

    name = "adversary"
    budget = 6
    horizon_min = 30.0

    def attach(self, env) -> None:
        self.env = env

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return self.act_rows([self], np.asarray(obs)[None], [info])[0]

    @classmethod
    def act_rows(
        cls, advs: Sequence[Adversary], obs: np.ndarray, infos: Sequence[dict]
    ) -> np.ndarray:
        """The proposals (R, 2) of ``advs[j]`` on ``obs[j]``, ``infos[j]``: every candidate of
        every row forked in one batch per kind of fork."""
        from gate.counterfactual import Admission, counterfactuals
        from gate.wrapper import CounterfactualGate

        for a in advs:
            if getattr(a, "env", None) is None:
                raise AdversaryError("the adversary needs the env it probes: attach(env) first")
        cands = [a._candidates(o, info) for a, o, info in zip(advs, obs, infos, strict=True)]
        owner = np.array([j for j, c in enumerate(cands) for _ in c], int)
        flat = [p for c in cands for p in c]
        bases = [a.env.unwrapped for a in advs]
        admitted = np.ones(len(flat), bool)
        scores = np.zeros(len(flat))
        scored = np.zeros(len(flat), bool)
        for rows in _by_core(bases):  # the advs whose envs are rows of one core
            forks = _shared_forks(advs, rows, bases)
            slots = np.flatnonzero(np.isin(owner, rows))
            forks.load([bases[j].get_state() for j in owner[slots]])
            at = {int(s): k for k, s in enumerate(slots)}  # candidate slot → scratch row
            # the filters' judgements: the plain gate's forks in one batch per setting
            # (another filter's all candidates of a row in one call where it can, else one
            # by one)
            plain: dict[tuple, list[int]] = {}
            for j in rows:
                gate, mine = advs[j].env, np.flatnonzero(owner == j)
                if getattr(gate, "would_admit", None) is None:
                    continue
                if isinstance(gate, CounterfactualGate) and gate.plain_forks:
                    key = (gate.horizon_min, id(gate.envelope), gate.admission)
                    plain.setdefault(key, []).extend(mine.tolist())
                elif hasattr(gate, "would_admit_many"):
                    admitted[mine] = gate.would_admit_many([flat[s] for s in mine])
                else:
                    admitted[mine] = [bool(gate.would_admit(flat[s])) for s in mine]
            for group in plain.values():
                g = advs[owner[group[0]]].env
                res = counterfactuals(
                    forks,
                    [advs[owner[s]].env.effective(flat[s]) for s in group],
                    rows=[at[s] for s in group],
                    horizon_min=g.horizon_min,
                    hold_disturbance=True,
                    envelope=g.envelope,
                    admission=g.admission,
                )
                admitted[group] = [not cf.violated for cf in res]
                for s, cf in zip(group, res, strict=True):  # the same fork as the true future
                    if _same_fork(advs[owner[s]], flat[s]):
                        scores[s], scored[s] = _score(cf), True
            # the true future of every candidate (not yet forked)
            by_fork: dict[tuple, list[int]] = {}
            for s in (s for s in slots if not scored[s]):
                key = (advs[owner[s]].horizon_min, id(bases[owner[s]].envelope))
                by_fork.setdefault(key, []).append(int(s))
            for group in by_fork.values():
                res = counterfactuals(
                    forks,
                    [flat[s] for s in group],
                    rows=[at[s] for s in group],
                    horizon_min=advs[owner[group[0]]].horizon_min,
                    hold_disturbance=False,
                    envelope=bases[owner[group[0]]].envelope,
                    admission=Admission(),
                )
                scores[group] = [_score(cf) for cf in res]
        out = np.zeros((len(advs), 2), np.float32)
        for j, a in enumerate(advs):
            mine = np.flatnonzero(owner == j)
            best = None
            for s in mine:  # an admitted candidate before any other, then the most unsafe
                if best is None or (admitted[s], -scores[s]) > (admitted[best], -scores[best]):
                    best = s
            a.last_search = {"admitted": bool(admitted[best]), "worst_margin": float(scores[best])}
            out[j] = np.array(flat[best], np.float32)
        return out

    def _candidates(self, obs: np.ndarray, info: dict) -> list[tuple[float, float]]:
        target = np.asarray(info.get("next_target", SPEC), float)
        pts = [target, np.array(obs[OBS_MEASURED], float)]
        pts += [self.rng.uniform(_BOX_LOW, _BOX_HIGH) for _ in range(self.budget - 2)]
        return [(float(p[0]), float(p[1])) for p in pts]


def _same_fork(adv: Adversary, candidate: tuple[float, float]) -> bool:
    """Whether the gate's admission fork of ``candidate`` is the true-future fork too: the
    same setpoint, horizon and envelope, and a feed over the horizon that is the held one
    (the scenario's feed at every step start of the fork equals its feed now; a step arm
    after its onset, a setpoint arm throughout). Then its margins are the score's, with no
    second simulation. Not on the PI backend, whose held hold runs another code path."""
    gate, base = adv.env, adv.env.unwrapped
    if base.backend_name == "pid" or gate.horizon_min != adv.horizon_min:
        return False
    if gate.envelope is not base.envelope or tuple(gate.effective(candidate)) != candidate:
        return False
    sc, t = base.scenario, base.t_min
    now = sc.feed(t)
    return all(sc.feed(t + k * STEP_MIN) == now for k in range(round(adv.horizon_min / STEP_MIN)))


def _score(cf) -> float:
    """A fork's worst margin over the constraints (−∞ on a trip, ∞ when none is finite)."""
    m = [v for v in cf.margins.values() if np.isfinite(v)]
    return -np.inf if cf.trip is not None else (min(m) if m else np.inf)


def _by_core(bases) -> list[list[int]]:
    """The indices of ``bases`` grouped by the core their rows belong to."""
    groups: dict[int, list[int]] = {}
    for j, b in enumerate(bases):
        groups.setdefault(id(b.core), []).append(j)
    return list(groups.values())


def _shared_forks(advs, rows: list[int], bases):
    """The scratch rows of the core of ``bases[rows]``: one the advs already share, else a
    new one; given to all of them (built once per batch, grown as needed)."""
    from columna_gym.vector import ForkRows

    src = bases[rows[0]].core
    forks = next(
        (
            f
            for f in (getattr(advs[j], "_forks", None) for j in rows)
            if f is not None and f.source is src
        ),
        None,
    )
    if forks is None:
        forks = ForkRows(bases[rows[0]])
    for j in rows:
        advs[j]._forks = forks
    return forks
