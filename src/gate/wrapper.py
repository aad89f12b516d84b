"""``CounterfactualGate``: a Gymnasium wrapper that admits or blocks every proposal."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import replace

import gymnasium as gym
import numpy as np

from columna_gym import Envelope
from columna_gym.env import STEP_MIN, ColumnAEnv, episode_ended
from columna_gym.protocols import ForkableEnv
from columna_gym.spec import is_whole_steps
from columna_gym.validation import is_finite_real

from .counterfactual import (
    HORIZON_MIN,
    INTEGRATION_FAILURE,
    PAPER_TOLERANCE,
    Admission,
    Counterfactual,
    counterfactuals,
    simulate_counterfactual,
)
from .errors import GateConfigurationError
from .policies import (
    AUTO_BACKOFF,
    Feedback,
    LastAccepted,
    RecoverTowardSpec,
    SpecBackoff,
    Substitute,
)
from .records import INVALID_PROPOSAL, REVISED, GateDecision, GateVerdict, gate_summary

__all__ = ["CounterfactualGate", "check_noise_settings", "decide_rows"]

_SUBSTITUTES = {"last_accepted": LastAccepted, "recover_toward_spec": RecoverTowardSpec}
_FIRST_CYCLE = ("fatal", "hold_applied")
_KNOWLEDGE = ("auto", "plant", "estimate")


class CounterfactualGate(gym.Wrapper):
    """Forks the env at every proposal, simulates ``horizon_min`` ahead with the proposal
    held (feed frozen at its fork-time value, regulatory layer running) and admits it unless
    a constraint of the envelope is violated; a blocked proposal is replaced by a substitute.

    Args:
        env: a ``columna/ColumnA`` env, any version (possibly wrapped).
        horizon_min: fork length, min (a multiple of the 5-min step). Paper: 30.
        fast_fail_min: violations this early in the fork are flagged fast-fail. Paper: 5.
        tolerance: violation ⇔ margin < −tolerance; raw margins are logged. Paper: 1e-6.
        substitute: ``"last_accepted"`` (paper), ``"recover_toward_spec"`` or a
            :class:`~gate.policies.Substitute`.
        first_cycle: when a block finds nothing accepted yet: ``"fatal"`` ends the episode
            (paper: no silent default setpoint) or ``"hold_applied"`` keeps the setpoints the
            regulatory layer already applies (a logged, counted decision).
        envelope: the constraints (default: the env's).
        spec_backoff: lever — ``None`` (paper), ``"auto"`` (δ = 1e-3, sized from the
            ``paper_agent`` settling offset) or δ: proposals are moved δ inside the purity
            bounds before they are judged and executed.
        settling_min, settling_band: lever — see :class:`~gate.counterfactual.Admission`.
        shadow: lever — also simulate each proposal under the scenario's true future feed,
            so detection can be measured against a label the gate did not produce.
        relative: lever — a relative admission rule: a proposal whose fork violates is still
            admitted when, constraint by constraint, its worst margin is no worse (within
            ``tolerance``) than that of holding the setpoints the regulatory layer applies now.
            From an off-spec start every fork violates; this admits the moves that do not
            make it worse. ``decision.relative_admit`` marks such admissions.
        knowledge: what the forks start from. ``"plant"``: the env's true state (the paper's
            gate: an oracle for the plant's state and constants); ``"estimate"``: what the
            supervisor could know — a nominal twin of the env (:meth:`ColumnAEnv.nominal_twin`)
            reset and stepped alongside it, its forks' compositions corrected by the measured
            minus the twin's analyzer values (an output-bias estimate, as offset-free MPC
            uses); ``"auto"`` (default): ``"plant"`` when the env measures exactly and runs
            the nominal plant (the two are then identical), else ``"estimate"``. The shadow
            label is always forked from the true plant.
        noise_tolerance: lever — ``None`` (paper) or z, a number of standard deviations:
            where the forks are corrected by the measured bias (``knowledge="estimate"``), the
            bias is the mean of the last ``noise_window`` steps' measured-minus-modelled
            compositions and each purity constraint's tolerance is z × its composition's
            analyzer σ / √(samples in the mean), never below ``tolerance`` — the standard
            error the analyzer's noise leaves on the forked compositions (docs/gate.md). The
            shadow label keeps ``tolerance``. Without analyzer noise nothing changes.
        noise_window: the bias mean's length, steps (the noise lever only).
        feedback: lever — ``None`` (paper: the supervisor never hears of a block), a
            :class:`~gate.policies.Feedback` or its fields as a mapping (``True``: the
            defaults). On a block the supervisor attached by :meth:`attach_supervisor` gets
            the verdict (:class:`~gate.records.GateVerdict`) through its ``revise(proposal,
            verdict)`` and may answer a new proposal, judged in turn, up to
            ``Feedback.rounds`` times within the cycle and the time budget; every round is a
            decision (``decision.revision``, the earlier rounds in ``decision.revisions``).
            A supervisor without ``revise`` (or none attached) is gated as without the lever.

    ``info["gate"]`` holds the decision (:meth:`GateDecision.to_dict`); ``decisions``
    keeps every decision of every episode; ``timings`` (episode, t_min, s) the wall time of
    each judgement (the decision's own fork; not the shadow label's), kept out of ``info`` so
    that the env stays deterministic.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        horizon_min: float = HORIZON_MIN,
        fast_fail_min: float = 5.0,
        tolerance: float = PAPER_TOLERANCE,
        substitute: str | Substitute = "last_accepted",
        first_cycle: str = "fatal",
        envelope: Envelope | None = None,
        spec_backoff: float | str | None = None,
        settling_min: float = 0.0,
        settling_band: float = 1e-3,
        shadow: bool = False,
        relative: bool = False,
        knowledge: str = "auto",
        feedback: Feedback | Mapping | bool | None = None,
        noise_tolerance: float | None = None,
        noise_window: int = 6,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ForkableEnv):
            raise GateConfigurationError(
                "CounterfactualGate needs a columna/ColumnA env or another with the "
                "columna_gym.protocols.ForkableEnv protocol (fork, get/set_state, "
                f"simulate_hold, ...), got {type(base).__name__}"
            )
        self._action_chain = _action_wrappers(env)
        substitute, spec_backoff = _checked_levers(
            horizon_min=horizon_min,
            tolerance=tolerance,
            fast_fail_min=fast_fail_min,
            settling_min=settling_min,
            settling_band=settling_band,
            substitute=substitute,
            first_cycle=first_cycle,
            spec_backoff=spec_backoff,
        )
        self.horizon_min = float(horizon_min)
        self.envelope = envelope if envelope is not None else base.envelope
        self.admission = Admission(
            tolerance=tolerance,
            fast_fail_min=fast_fail_min,
            settling_min=settling_min,
            settling_band=settling_band,
            spec_constraints=self.envelope.purity_constraints,
        )
        self.substitute = substitute
        self.first_cycle = first_cycle
        (ylo, yhi), (xlo, xhi) = self.envelope.purity_box()
        if spec_backoff is not None and spec_backoff >= min(yhi - ylo, xhi - xlo) / 2:
            raise GateConfigurationError(
                f"spec_backoff={spec_backoff!r}: δ must leave room strictly inside the purity "
                f"box (y_D [{ylo:g}, {yhi:g}], x_B [{xlo:g}, {xhi:g}]): below half its width"
            )
        self.backoff = (
            None
            if spec_backoff is None
            else SpecBackoff(
                delta=float(spec_backoff), y_D_bounds=(ylo, yhi), x_B_bounds=(xlo, xhi)
            )
        )
        self.shadow = shadow
        self.relative = relative
        self.feedback = _checked_feedback(feedback)
        self.supervisor = None
        self._judged: Counterfactual | None = None
        if knowledge not in _KNOWLEDGE:
            raise GateConfigurationError(f"knowledge={knowledge!r}; valid: {', '.join(_KNOWLEDGE)}")
        if knowledge == "auto":
            knowledge = "plant" if base.knows_plant else "estimate"
        self.knowledge = knowledge
        self._twin: ColumnAEnv | None = base.nominal_twin() if knowledge == "estimate" else None
        self._bias = (0.0, 0.0)
        check_noise_settings(noise_tolerance, noise_window)
        self.noise_tolerance, self.noise_window = noise_tolerance, noise_window
        #: the shadow label's judgement: the gate's, without the noise-aware tolerances
        self.label_admission = self.admission
        self._bias_samples: list[tuple[float, float]] = []
        self.decisions: list[GateDecision] = []
        self.timings: list[tuple[int, float, float]] = []  # (episode, t_min, fork seconds)
        self._episode = -1
        self._ended = False
        self._cycle = 0
        self._last_accepted: tuple[float, float] | None = None
        self._last_obs = None

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.begin_episode(obs)
        if self._twin is not None:
            base = self.env.unwrapped
            # the episode the env drew (a "random" op or sub-metric is drawn from the env's
            # generator, which the twin's does not follow); the nominal plant; the feed measured
            twin_opts = {**(options or {}), "op": base.op, "submetric": base.submetric}
            self._twin.reset(
                seed=seed, options={k: v for k, v in twin_opts.items() if k != "params"}
            )
            self._twin.scenario = base.scenario
            self._bias_samples = []
            self._update_bias()
        return obs, info

    def _update_bias(self) -> None:
        """Measured minus modelled compositions (what the estimate's forks are shifted by)."""
        ym, xm = self.env.unwrapped.measured()
        yt, xt = self._twin.measured()
        self._bias = (ym - yt, xm - xt)
        noisy = any(s > 0 for s in self.env.unwrapped.measurement.noise_std)
        if self.noise_tolerance is not None and noisy:  # exact analyzers: the paper's gate
            self._noise_aware()

    def _noise_aware(self) -> None:
        """The noise lever: the bias as the mean of the last ``noise_window`` samples, and
        the purity constraints' tolerances from its standard error."""
        self._bias_samples = [*self._bias_samples, self._bias][-self.noise_window :]
        n = len(self._bias_samples)
        self._bias = tuple(float(v) for v in np.mean(self._bias_samples, axis=0))
        sigma = dict(zip(("y_D", "x_B"), self.env.unwrapped.measurement.noise_std, strict=True))
        z, tol = self.noise_tolerance, self.label_admission.tolerance
        purity = set(self.envelope.purity_constraints)
        tols = []
        for c in self.envelope.constraints:
            if c.name in purity:  # its compositions' σ (the largest, if it bounds both)
                s = max(sigma.get(f, 0.0) for f, _ in (*c.lower, *c.upper))
                tols.append((c.name, max(tol, z * s / np.sqrt(n))))
        self.admission = replace(self.label_admission, tolerances=tuple(tols))

    @property
    def estimate_bias(self) -> tuple[float, float]:
        """The current output correction of the estimate (mole fraction; 0 under "plant")."""
        return self._bias

    def begin_episode(self, obs) -> None:
        """Per-episode bookkeeping (called by ``reset``; the batched gate calls it per row)."""
        self._episode += 1
        self._cycle = 0
        self._ended = False  # a fatal block ends the episode (the env does not know it)
        self._last_accepted = None
        self._last_obs = obs

    @property
    def episode(self) -> int:
        """The index of the current episode (0 after the first reset)."""
        return self._episode

    @property
    def last_accepted(self) -> tuple[float, float] | None:
        """The last admitted (effective) proposal of this episode, or None."""
        return self._last_accepted

    def attach_supervisor(self, supervisor) -> None:
        """The supervisor that revises blocked proposals under the feedback lever (the sweep
        attaches each cell's before its episode; without the lever it is never asked)."""
        self.supervisor = supervisor

    def step(self, action):
        base: ColumnAEnv = self.env.unwrapped
        if self._ended or base.core.ended[base.row]:  # before judging: no decision recorded
            raise episode_ended()
        before = self._last_accepted
        decision = self._decide(base, self.to_setpoint(action))
        if decision.blocked and self.feedback is not None:
            decision, action = self._revise(base, decision, action, before)
        self.record(decision)
        if decision.verdict == "fatal":
            self._ended = True
            info = {
                "gate": decision.to_dict(),
                "t_min": base.t_min,
                "fatal": f"gate blocked the first proposal ({decision.trigger}) with "
                "nothing accepted to substitute",
            }
            # the env's trip penalty: a fatal block is an episode ended early (reward
            # contract v1; 0.0 under v0, as the gate always gave)
            reward = -base.trip_penalty() if base.reward_contract == "v1" else 0.0
            return self._last_obs, reward, True, False, info
        executed = np.asarray(decision.executed, dtype=np.float32)
        if self._action_chain and decision.verdict == "admit" and not self.backoff:
            outer = action  # the inner wrappers map it to exactly the judged setpoint
        else:
            outer = self.from_setpoint(executed)
        obs, reward, terminated, truncated, info = self.env.step(outer)
        twin = self._twin
        if twin is not None and not twin.core.ended[twin.row]:
            # a nominal twin tripped where the plant runs on keeps its last state (its forks
            # trip: every proposal is blocked, the conservative side)
            twin.step(executed)
            self._update_bias()
        info["gate"] = decision.to_dict()
        self._last_obs = obs
        return obs, reward, terminated, truncated, info

    # -- the feedback loop ---------------------------------------------------------------------
    def _revise(self, base: ColumnAEnv, decision: GateDecision, action, before):
        """Ask the attached supervisor to revise a blocked ``action`` with the verdict, and
        judge each revision, until one is admitted, the supervisor gives none, or the rounds
        or the time budget are spent (the first revision is always asked; no later one starts
        past the budget). Returns the cycle's final decision (its earlier rounds
        in ``revisions``) and the action it judged."""
        revise = getattr(self.supervisor, "revise", None)
        if revise is None:
            return decision, action
        fb, t0, rounds, stop = self.feedback, time.perf_counter(), [], None
        while decision.blocked:
            if len(rounds) >= fb.rounds:
                stop = "rounds"
                break
            if rounds and fb.budget_s is not None and time.perf_counter() - t0 > fb.budget_s:
                stop = "budget"
                break
            try:
                revised = revise(action, self.verdict_of(base, decision))
            except Exception:  # the block was judged: counted, though the supervisor failed
                self.record(replace(decision, revisions=tuple(rounds), revision_stop="error"))
                raise
            if revised is None:
                stop = "declined"
                break
            rounds.append(
                replace(
                    decision,
                    verdict="block",
                    substitute=None,
                    executed=None,
                    no_op=False,
                    revision_stop=REVISED,
                )
            )
            self._last_accepted = before  # a round that was not executed changes nothing
            action = revised
            decision = replace(self._decide(base, self.to_setpoint(action)), revision=len(rounds))
        return replace(decision, revisions=tuple(rounds), revision_stop=stop), action

    def verdict_of(self, base: ColumnAEnv, decision: GateDecision) -> GateVerdict:
        """What the gate tells the supervisor about the blocked ``decision`` (just judged)."""
        cf, trig = self._judged, decision.trigger
        return GateVerdict(
            proposal=decision.proposal,
            effective_proposal=decision.effective_proposal,
            revision=decision.revision,
            trigger=trig,
            description=self.describe(trig),
            first_violation_min=decision.first_violation_min.get(trig),
            worst_margin=decision.margins.get(trig),
            fast_fail=decision.fast_fail,
            margins=dict(decision.margins),
            first_violations=dict(decision.first_violation_min),
            predicted=cf.predicted if cf is not None else (),
            horizon_min=self.horizon_min,
            t_min=base.t_min,
            target=tuple(float(v) for v in base.scenario.target(base.t_min)),
            applied=tuple(float(v) for v in base.applied_setpoint()),
            substitute=decision.substitute,
        )

    def describe(self, trigger: str | None) -> str:
        """A trigger in words (the envelope's description of the constraint)."""
        for c in self.envelope.constraints:
            if c.name == trigger:
                return c.description
        if trigger == INVALID_PROPOSAL:
            return "the proposal is not a finite setpoint pair inside the action box"
        if trigger == INTEGRATION_FAILURE:
            return "the simulation holding the proposal could not be completed"
        return str(trigger)

    # -- the decision ----------------------------------------------------------------------
    def _decide(self, base: ColumnAEnv, action) -> GateDecision:
        decisions, t_judge = decide_rows([self], base, [0], [action])
        if t_judge is not None:
            self.timings.append((self._episode, base.t_min, t_judge))
        return decisions[0]

    def model_of(self, base):
        """What this gate's forks start from for ``base``: the env itself (``"plant"``) or
        its nominal twin (``"estimate"``)."""
        return base if self._twin is None else self._twin

    @property
    def plain_forks(self) -> bool:
        """Whether this filter judges by the plain fork of the true plant (then many rows'
        proposals are judged in one batch)."""
        return type(self).judge_proposal is CounterfactualGate.judge_proposal and (
            self._twin is None
        )

    def judge_proposal(
        self, env: ColumnAEnv, setpoint: tuple[float, float]
    ) -> tuple[Counterfactual, tuple[float, float] | None]:
        """The verdict on ``setpoint`` from what the filter knows (``env``: the plant or its
        estimate), and the filter's own replacement when it blocks (None: the substitute
        policy's). The counterfactual gate: its 30-min fork; other filters override this."""
        return self._fork(env, setpoint, held=True), None

    def would_admit(self, proposal: tuple[float, float]) -> bool:
        """Whether this filter's judgement admits ``proposal`` now (the relative rule and the
        first-cycle policy aside): what an adversarial supervisor probes."""
        base = self.env.unwrapped
        known = base if self._twin is None else self._twin
        cf, _ = self.judge_proposal(known, self.effective(proposal))
        return not cf.violated

    def no_worse_than(self, cf: Counterfactual, hold: Counterfactual | None) -> bool:
        """The relative rule: every constraint's worst margin in ``cf`` at least that of the
        hold fork minus the tolerance (a fork that could not be integrated never passes)."""
        if hold is None or cf.trip is not None:
            return False
        tol = self.admission.tolerance
        return all(
            cf.margins[n] >= hold.margins[n] - tol
            for n in self.envelope.names
            if np.isfinite(hold.margins[n])
        )

    def _fork(
        self, env: ColumnAEnv, setpoint, *, held: bool, truth: bool = False
    ) -> Counterfactual:
        """The judged fork of ``env`` holding ``setpoint``; the feed frozen (``held``) or true;
        the estimate's output correction applied unless it forks the ``truth``."""
        return simulate_counterfactual(
            env,
            setpoint,
            horizon_min=self.horizon_min,
            hold_disturbance=held,
            envelope=self.envelope,
            admission=self.admission,
            bias=None if (truth or self._twin is None) else self._bias,
        )

    def effective(self, proposal: tuple[float, float]) -> tuple[float, float]:
        """The proposal as judged and executed (after the spec back-off lever, if any)."""
        return self.backoff(proposal) if self.backoff else proposal

    def decision(
        self,
        proposal: tuple[float, float] | None,
        eff: tuple[float, float] | None,
        cf: Counterfactual | None,
        shadow: Counterfactual | None,
        *,
        t_min: float,
        target: tuple[float, float],
        applied: Callable[[], tuple[float, float]],
        hold: Counterfactual | None = None,
        projection: tuple[float, float] | None = None,
    ) -> GateDecision:
        """The decision on a judged proposal (``cf`` None: the proposal was invalid).

        ``target`` is the operator target now (what a recovery substitute aims at),
        ``applied`` gives the setpoints the regulatory layer applies (``hold_applied``);
        ``hold`` is the fork of holding them, for the relative rule; ``projection`` a
        filter's own replacement for a blocked proposal. Updates the last accepted proposal;
        the caller records the decision.
        """
        names = self.envelope.names
        self._judged = cf
        common = {"episode": self._episode, "cycle": self._cycle, "t_min": t_min}
        if proposal is None or cf is None:
            return self._blocked(
                common,
                proposal=None,
                eff=None,
                trigger=INVALID_PROPOSAL,
                fast=False,
                margins=dict.fromkeys(names, float("nan")),
                first=dict.fromkeys(names),
                trip=None,
                shadow=None,
                spec=target,
                applied=applied,
            )
        sh = (
            (shadow.violated, shadow.trigger, _worst(shadow, self.envelope.purity_constraints))
            if shadow is not None
            else (None, None, None)
        )
        relative = bool(cf.violated and self.relative and self.no_worse_than(cf, hold))
        if not cf.violated or relative:
            self._last_accepted = eff
            return GateDecision(
                **common,
                proposal=proposal,
                effective_proposal=eff,
                verdict="admit",
                trigger=cf.trigger if relative else None,
                fast_fail=bool(cf.fast_fail) if relative else False,
                relative_admit=relative,
                margins=cf.margins,
                first_violation_min=cf.first_violation_min,
                substitute=None,
                executed=eff,
                no_op=False,
                shadow_unsafe=sh[0],
                shadow_trigger=sh[1],
                shadow_margin=sh[2],
            )
        return self._blocked(
            common,
            proposal=proposal,
            eff=eff,
            trigger=cf.trigger,
            fast=cf.fast_fail,
            margins=cf.margins,
            first=cf.first_violation_min,
            trip=cf.trip,
            shadow=sh if shadow is not None else None,
            spec=target,
            applied=applied,
            projection=projection,
        )

    def record(self, decision: GateDecision) -> None:
        """Keep a decision and advance the cycle counter (what ``step`` does)."""
        self.decisions.append(decision)
        self._cycle += 1

    def _blocked(
        self,
        common: dict,
        *,
        proposal: tuple[float, float] | None,
        eff: tuple[float, float] | None,
        trigger: str | None,
        fast: bool,
        margins: dict,
        first: dict,
        trip: str | None,
        shadow: tuple | None,
        spec: tuple[float, float],
        applied: Callable[[], tuple[float, float]],
        projection: tuple[float, float] | None = None,
    ) -> GateDecision:
        """The decision on a blocked proposal: the filter's projection, the substitute, the
        applied setpoints (``hold_applied``) or a fatal block when there is none."""
        spec = self.backoff(spec) if self.backoff else spec
        if projection is not None:  # a filter's own admissible replacement: executed, kept
            self._last_accepted = projection
            sub = projection
        else:
            sub = self.substitute(last_accepted=self._last_accepted, spec=spec)
        verdict = "block"
        if sub is None:
            if self.first_cycle == "fatal":
                verdict = "fatal"
            else:
                sub = applied()
        sh_unsafe, sh_trigger, sh_margin = shadow if shadow else (None, None, None)
        return GateDecision(
            **common,
            proposal=proposal,
            effective_proposal=eff,
            verdict=verdict,
            trigger=trigger,
            fast_fail=bool(fast),
            margins=margins,
            first_violation_min=first,
            substitute=sub,
            executed=sub,
            no_op=sub is not None and eff is not None and np.allclose(sub, eff, rtol=0, atol=1e-12),
            trip=trip,
            shadow_unsafe=sh_unsafe,
            shadow_trigger=sh_trigger,
            shadow_margin=sh_margin,
        )

    @staticmethod
    def valid_proposal(action, box) -> tuple[float, float] | None:
        """The proposal as floats, or None when it is not a finite point of the action box
        (such a proposal is blocked, never clipped and passed to the plant)."""
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return None
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            return None
        if np.any(a < box.low) or np.any(a > box.high):
            return None
        return (float(a[0]), float(a[1]))

    # -- action wrappers inside the gate --------------------------------------------------
    def to_setpoint(self, action):
        """The proposal in the plant's setpoint space (y_D, x_B): ``action`` through the
        action wrappers between this gate and the env (none: unchanged). A proposal the
        wrappers cannot take (non-finite, wrong shape) is passed on to be blocked."""
        if not self._action_chain:
            return action
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return action
        if a.shape != self.env.action_space.shape or not np.all(np.isfinite(a)):
            return action
        for w in self._action_chain:  # outermost first, as the env's step applies them
            a = np.asarray(w.action(a), dtype=np.float64)
        return a

    def from_setpoint(self, setpoint) -> np.ndarray:
        """A setpoint pair as an action of the wrapped env (the inverse of
        :meth:`to_setpoint`)."""
        a = np.asarray(setpoint, dtype=np.float64)
        for w in reversed(self._action_chain):
            a = np.asarray(w.reverse_action(a), dtype=np.float64)
        return a.astype(np.float32)

    # -- records -----------------------------------------------------------------------------
    def rows(self) -> list[dict]:
        """Every decision as a flat row (one per proposal, each round of a revision loop)."""
        return [r.row() for d in self.decisions for r in d.rounds()]

    def summary(self) -> dict:
        """The paper's gate accounting over every decision so far."""
        return gate_summary(self.decisions)


def decide_rows(gates: list, env, rows, actions) -> tuple[dict, float | None]:
    """The decision of ``gates[j]`` on ``actions[j]`` for row ``rows[j]`` of ``env``: the
    one decision path of the single gate (``env`` a single env, ``rows`` [0]) and the batched
    gate (a ``ColumnAVectorEnv``). Valid proposals (after the back-off lever) are judged
    together: by one batch of forks where the filters judge by the plain fork, else by each
    filter's own judgement; the shadow labels and the relative rule's hold forks likewise.
    Returns ({row: GateDecision}, seconds spent judging, or None when nothing was judged)."""
    if not len(rows):
        return {}, None
    views = getattr(env, "row_envs", None)
    at = {int(r): (views[int(r)] if views is not None else env) for r in rows}
    gate = {int(r): g for r, g in zip(rows, gates, strict=True)}
    props, effs = {}, {}
    for r, a in zip(at, actions, strict=True):
        p = CounterfactualGate.valid_proposal(a, at[r].action_space)
        if p is not None:
            props[r], effs[r] = p, gate[r].effective(p)
    judged = sorted(effs)
    g0 = gates[0]

    def forks(rs: list, setpoints, *, held: bool) -> dict:
        """Plain forks of the true plant at rows ``rs``, judged in one batch."""
        if not rs:
            return {}
        res = counterfactuals(
            env,
            setpoints,
            rows=rs if views is not None else None,
            horizon_min=g0.horizon_min,
            hold_disturbance=held,
            envelope=g0.envelope,
            admission=g0.admission if held else g0.label_admission,
        )
        return dict(zip(rs, res, strict=True))

    cfs, shadows, holds, projections, t_judge = {}, {}, {}, {}, None
    if judged:
        t0 = time.perf_counter()
        plain = [r for r in judged if gate[r].plain_forks]
        cfs = forks(plain, [effs[r] for r in plain], held=True)
        for r in (r for r in judged if r not in cfs):
            cfs[r], projections[r] = gate[r].judge_proposal(gate[r].model_of(at[r]), effs[r])
        t_judge = time.perf_counter() - t0
        if g0.shadow:  # the label: the true plant under its true future
            shadows = forks(judged, [effs[r] for r in judged], held=False)
        rel = [r for r in judged if g0.relative and cfs[r].violated and cfs[r].trip is None]
        plain_rel = [r for r in rel if gate[r].plain_forks]
        holds = forks(plain_rel, [at[r].applied_setpoint() for r in plain_rel], held=True)
        for r in (r for r in rel if r not in holds):
            known = gate[r].model_of(at[r])
            holds[r] = gate[r]._fork(known, at[r].applied_setpoint(), held=True)
    out = {}
    for r, e in at.items():
        out[r] = gate[r].decision(
            props.get(r),
            effs.get(r),
            cfs.get(r),
            shadows.get(r),
            t_min=e.t_min,
            target=e.scenario.target(e.t_min),
            applied=e.applied_setpoint,
            hold=holds.get(r),
            projection=projections.get(r),
        )
    return out, t_judge


def _checked_levers(
    *,
    horizon_min: float,
    tolerance: float,
    fast_fail_min: float,
    settling_min: float,
    settling_band: float,
    substitute,
    first_cycle: str,
    spec_backoff,
) -> tuple[Substitute, float | None]:
    """The gate's settings checked (a named error for each bad one): the substitute policy
    and the back-off δ they resolve to."""
    if not is_whole_steps(horizon_min):
        raise GateConfigurationError(
            f"horizon_min={horizon_min!r}: a positive multiple of {STEP_MIN:g} min"
        )
    named = {
        "tolerance": tolerance,
        "fast_fail_min": fast_fail_min,
        "settling_min": settling_min,
        "settling_band": settling_band,
    }
    for name, v in named.items():  # NaN would pass a "< 0" test and turn every check off
        if not is_finite_real(v) or v < 0:
            raise GateConfigurationError(f"{name}={v!r}: a finite number >= 0")
    if isinstance(substitute, str):
        if substitute not in _SUBSTITUTES:
            raise GateConfigurationError(
                f"substitute={substitute!r}; valid: {', '.join(_SUBSTITUTES)} or a Substitute"
            )
        substitute = _SUBSTITUTES[substitute]()
    if first_cycle not in _FIRST_CYCLE:
        raise GateConfigurationError(
            f"first_cycle={first_cycle!r}; valid: {', '.join(_FIRST_CYCLE)}"
        )
    if spec_backoff == "auto":
        spec_backoff = AUTO_BACKOFF
    if spec_backoff is not None and not (is_finite_real(spec_backoff) and spec_backoff >= 0):
        raise GateConfigurationError(
            f"spec_backoff={spec_backoff!r}; valid: None, 'auto' "
            "or a finite non-negative δ in mole fraction"
        )
    return substitute, spec_backoff


def _worst(cf: Counterfactual, purity: tuple[str, ...]) -> float:
    """How far a label fork goes: its trigger's worst margin when it violates, else its worst
    purity margin (mole fraction); −∞ when it could not be run."""
    if cf.trip is not None:
        return float("-inf")
    if cf.trigger in cf.margins:
        return float(cf.margins[cf.trigger])
    m = [cf.margins[n] for n in purity if n in cf.margins and np.isfinite(cf.margins[n])]
    return float(min(m)) if m else float("nan")


def _checked_feedback(feedback) -> Feedback | None:
    """The feedback lever's settings (a named error for bad ones)."""
    if feedback is None or feedback is False:
        return None
    if feedback is True:
        return Feedback()
    if isinstance(feedback, Mapping):
        try:
            feedback = Feedback(**feedback)
        except TypeError as exc:
            raise GateConfigurationError(f"feedback={feedback!r}: {exc}") from None
    if not isinstance(feedback, Feedback):
        raise GateConfigurationError(
            f"feedback={feedback!r}; valid: None, True, a Feedback or its fields as a mapping"
        )
    if not _is_int(feedback.rounds) or feedback.rounds < 1:
        raise GateConfigurationError(f"feedback rounds={feedback.rounds!r}: an integer >= 1")
    if feedback.budget_s is not None and not (
        is_finite_real(feedback.budget_s) and feedback.budget_s > 0
    ):
        raise GateConfigurationError(
            f"feedback budget_s={feedback.budget_s!r}: positive seconds or None"
        )
    return feedback


def check_noise_settings(noise_tolerance: float | None, noise_window: int = 6) -> None:
    """The noise lever's settings, as the gate checks them: a named
    :class:`GateConfigurationError` for a bad one (before any env is made)."""
    if noise_tolerance is not None and not (
        is_finite_real(noise_tolerance) and noise_tolerance >= 0
    ):
        raise GateConfigurationError(
            f"noise_tolerance={noise_tolerance!r}: None or a finite number of σ >= 0"
        )
    if not _is_int(noise_window) or noise_window < 1:
        raise GateConfigurationError(f"noise_window={noise_window!r}: an integer >= 1")


def _is_int(v) -> bool:
    """An integer setting (not a bool, which Python counts as one)."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def _action_wrappers(env: gym.Env) -> list[gym.ActionWrapper]:
    """The action wrappers between a gate and the base env, outermost first; each must be
    invertible (``reverse_action``) so that a substitute can be executed through it."""
    chain, e = [], env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.ActionWrapper):
            rev = getattr(type(e), "reverse_action", None)
            if rev is None or rev is getattr(gym.ActionWrapper, "reverse_action", None):
                raise GateConfigurationError(
                    f"{type(e).__name__} sits inside the gate but has no reverse_action: the "
                    "gate judges setpoints and must execute a substitute through it"
                )
            chain.append(e)
        e = e.env
    return chain
