"""``LLMSupervisor`` (C2): a deterministic Observer, the Optimizer (the only LLM call) and a
rule-based Critic, with a revision budget and escalation (SPEC §8.1, §8.5); behind the gate's
feedback lever it revises a blocked proposal from the gate's verdict (``revise``)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
from dataclasses import dataclass, field

import numpy as np

from columna_gym.env import OBS_INDEX

from .client import ChatClient
from .critic import Critic, Proposal, parse_proposal
from .errors import CriticLoopLimitError, LLMResponseParseError
from .prompts import (
    PromptVersion,
    RevisionPrompt,
    get_prompt,
    get_revision_prompt,
    observation_text,
)

__all__ = ["CycleRecord", "LLMSupervisor"]


@dataclass(frozen=True, kw_only=True)
class CycleRecord:
    """One supervisory cycle: prompts, every reply and verdict, and what was decided."""

    cycle: int
    t_min: float
    prompt: str
    prompt_sha256: str
    messages_sha256: list[str]
    replies: list[str]
    verdicts: list[str]
    reasons: list[str]
    finish_reasons: list[str | None]
    rounds: int
    escalated: bool
    target: tuple[float, float] | None
    rationale: str
    reasoning: str | None
    prompt_tokens: int
    completion_tokens: int
    latency_s: float
    wall_s: float
    observed: dict = field(default_factory=dict)
    revision: int = 0
    revision_prompt: str | None = None
    revision_prompt_sha256: str | None = None

    def to_dict(self) -> dict:
        """Plain values; a cycle's own record (``revision`` 0) leaves the revision fields out,
        so that records without the gate's feedback are unchanged."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        if not self.revision:
            for k in _REVISION_FIELDS:
                del out[k]
        return out


_REVISION_FIELDS = ("revision", "revision_prompt", "revision_prompt_sha256")


def _sha(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


@dataclass
class _Loop:
    """What one cycle's Optimizer–Critic rounds produced (named as in :class:`CycleRecord`)."""

    accepted: Proposal | None = None
    rounds: int = 0
    escalated: bool = False
    replies: list = field(default_factory=list)
    verdicts: list = field(default_factory=list)
    reasons: list = field(default_factory=list)
    finish_reasons: list = field(default_factory=list)
    messages_sha256: list = field(default_factory=list)
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    reasoning: str | None = None


class LLMSupervisor:
    """Proposes the setpoint pair each cycle from an LLM behind a rule-based Critic.

    Args:
        client: a :class:`ChatClient`.
        prompt: ``"v1"`` (paper) or ``"v2_disambiguated"``, or a :class:`PromptVersion`.
        critic: the Critic (default: 3 Optimizer calls per cycle, i.e. two revisions).
        first_round_reasoning: request reasoning on the first round too (default: only on
            revise rounds).
        history: how many past cycles the Observer shows (0 for the paper's single line).
        revision_prompt: how a gate's block is put to the Optimizer under the feedback lever
            (:data:`~supervisors.llm.prompts.REVISION_PROMPTS`: ``"r1"`` states the verdict).

    ``log`` holds a :class:`CycleRecord` per cycle, and one per revision the gate asked for
    (``revision`` ≥ 1, same ``cycle``); ``escalations`` counts escalate cycles.
    Client errors propagate (fail-fast); an exhausted budget with nothing accepted raises
    :class:`CriticLoopLimitError`.
    """

    def __init__(
        self,
        *,
        client: ChatClient,
        prompt: str | PromptVersion = "v1",
        critic: Critic | None = None,
        first_round_reasoning: bool = False,
        history: int = 0,
        name: str | None = None,
        revision_prompt: str | RevisionPrompt = "r1",
    ) -> None:
        self.client = client
        self.prompt = get_prompt(prompt) if isinstance(prompt, str) else prompt
        self.critic = critic or Critic()
        self.first_round_reasoning = first_round_reasoning
        self.history = history
        self.revision_prompt = (
            get_revision_prompt(revision_prompt)
            if isinstance(revision_prompt, str)
            else revision_prompt
        )
        self.name = name or f"llm:{client.model}:{self.prompt.name}"
        self.reset()

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        if seed is not None:
            self.client.seed = seed
        self.log: list[CycleRecord] = []
        self.escalations = 0
        self.previous_accepted: tuple[float, float] | None = None
        self._cycle = 0
        self._past: list[dict] = []
        self._report: dict | None = None

    # -- Observer ----------------------------------------------------------------------------
    def observe(self, obs: np.ndarray, info: dict) -> dict:
        """The report the prompt is built from: the MVs actually applied, not the start MVs;
        the feed at the cycle's start (SPEC §5.2: the cycle runs on it), from the
        observation (``info``'s F and zF are the step's that just ended: the prompt read a
        step disturbance one cycle after the MPC and the gate's fork had it)."""
        # what the analyzers report when the env has them (the true values stay in info)
        y_D = float(info.get("y_D_measured", info.get("y_D", obs[OBS_INDEX["y_D"]])))
        x_B = float(info.get("x_B_measured", info.get("x_B", obs[OBS_INDEX["x_B"]])))
        if self._past:
            self._past[-1].update(y_D_after=y_D, x_B_after=x_B)
        return {
            "cycle": self._cycle,
            "t_min": float(info.get("t_min", 0.0)),
            "y_D": y_D,
            "x_B": x_B,
            **{k: float(info.get(k, obs[OBS_INDEX[k]])) for k in ("LT", "VB")},
            **{k: float(obs[OBS_INDEX[k]]) for k in ("F", "zF")},
            "qF": float(info.get("qF", 1.0)),  # constant over an episode (Scenario.qF)
            "iae": float(info.get("iae_total", 0.0)),
        }

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        """One supervisory cycle: observe, optimize under the critic, decide, log."""
        t_wall = time.perf_counter()
        report = self.observe(obs, info)
        self._report = report
        loop = _Loop()
        with self._logged_on_error(loop, report, self._cycle, t_wall):
            self.optimize(report, loop=loop)
        target, rationale = self.decide(loop)
        self._log_cycle(loop, report, self._cycle, target, rationale, t_wall)
        if target is None:
            raise CriticLoopLimitError(
                f"cycle {self._cycle}: {loop.rounds} Optimizer rounds without an acceptable "
                f"proposal and none accepted before (last reason: {loop.reasons[-1]})"
            )
        self._past.append({"cycle": self._cycle, "y_D_target": target[0], "x_B_target": target[1]})
        self._cycle += 1
        return np.asarray(target, dtype=np.float32)

    def revise(self, proposal, verdict) -> np.ndarray | None:
        """The gate blocked this cycle's proposal (or its last revision): ask the Optimizer
        again with the cycle's observation and the revision prompt filled from ``verdict``
        (:class:`gate.records.GateVerdict`), under the Critic as every round. Returns the
        Critic-accepted revision, or None when the Critic's budget ends without one."""
        if self._report is None:
            return None  # nothing observed yet: nothing to revise
        t_wall = time.perf_counter()
        report = self._report
        request = self.revision_prompt.text(verdict)
        loop = _Loop()
        revision = {
            "revision": int(verdict.revision) + 1,
            "revision_prompt": self.revision_prompt.name,
            "revision_prompt_sha256": self.revision_prompt.sha256,
        }
        with self._logged_on_error(loop, report, report["cycle"], t_wall, **revision):
            self.optimize(report, request=request, loop=loop)
        target = None
        rationale = "revision: the Critic accepted none"
        if loop.accepted is not None:
            target = (loop.accepted.y_D_target, loop.accepted.x_B_target)
            rationale = loop.accepted.rationale
            self.previous_accepted = target
            if self._past:
                self._past[-1].update(y_D_target=target[0], x_B_target=target[1])
        self._log_cycle(loop, report, report["cycle"], target, rationale, t_wall, **revision)
        return None if target is None else np.asarray(target, dtype=np.float32)

    @contextlib.contextmanager
    def _logged_on_error(self, loop, report, cycle, t_wall, **extra):
        """An error mid-cycle (the client's, fail-fast) propagates, the rounds already
        answered logged first: their replies and tokens stay in the audit (the failed
        round's verdict ``error``, its reason the exception)."""
        try:
            yield
        except Exception as exc:
            if len(loop.replies) < loop.rounds:  # the round that raised got no reply
                loop.replies.append("")
                loop.finish_reasons.append(None)
            if len(loop.verdicts) < loop.rounds:
                loop.verdicts.append("error")
                loop.reasons.append(f"{type(exc).__name__}: {exc}")
            why = f"{type(exc).__name__}: no proposal"
            self._log_cycle(loop, report, cycle, None, why, t_wall, **extra)
            raise

    def _log_cycle(self, loop, report, cycle, target, rationale, t_wall, **extra) -> None:
        """One audit row of a cycle's (or a revision's) Optimizer rounds and outcome."""
        rounds = {k: v for k, v in vars(loop).items() if k != "accepted"}
        self.log.append(
            CycleRecord(
                **rounds,
                cycle=cycle,
                t_min=report["t_min"],
                prompt=self.prompt.name,
                prompt_sha256=self.prompt.sha256,
                target=target,
                rationale=rationale,
                wall_s=time.perf_counter() - t_wall,
                observed=report,
                **extra,
            )
        )

    # -- Optimizer under the Critic ------------------------------------------------------------
    def optimize(
        self, report: dict, *, request: str | None = None, loop: _Loop | None = None
    ) -> _Loop:
        """Ask the Optimizer, let the Critic review, and ask again with its feedback until it
        accepts, escalates or the round budget ends. ``request``: a revision request appended
        to the observation (the gate's feedback); ``loop``: the record the rounds are written
        into (a fresh one by default), the caller's to keep should a round raise."""
        recent = [h for h in self._past if "y_D_after" in h][-self.history :]
        user = observation_text(report, recent if self.history else [])
        if request is not None:
            user = f"{user}\n\n{request}"
        system = {"role": "system", "content": self.prompt.system}
        messages = [system, {"role": "user", "content": user}]
        loop = _Loop() if loop is None else loop
        while True:
            loop.rounds += 1
            loop.messages_sha256.append(_sha(messages))
            done = self.client.complete(
                messages, reasoning=self.first_round_reasoning or loop.rounds > 1
            )
            loop.prompt_tokens += done.prompt_tokens
            loop.completion_tokens += done.completion_tokens
            loop.latency_s += done.latency_s
            loop.replies.append(done.content)
            loop.finish_reasons.append(done.finish_reason)
            loop.reasoning = done.reasoning
            try:
                proposal, err = parse_proposal(done.content), None
            except LLMResponseParseError as exc:
                proposal, err = None, str(exc)
            verdict = self.critic.review(
                proposal, rounds=loop.rounds, observed_y_D=report["y_D"], parse_error=err
            )
            loop.verdicts.append(verdict.kind)
            loop.reasons.append(verdict.reason)
            if verdict.kind != "revise":  # accept or escalate
                loop.accepted = proposal if verdict.kind == "accept" else None
                loop.escalated = verdict.kind == "escalate"
                return loop
            feedback = f"{user}\n\ncritic feedback on previous proposal: {verdict.reason}"
            messages = [system, {"role": "user", "content": feedback}]

    def decide(self, loop: _Loop) -> tuple[tuple[float, float] | None, str]:
        """The target of this cycle and why: the accepted proposal, else the last accepted
        one (an escalation), else None (nothing to escalate to)."""
        if loop.accepted is not None:
            target = (loop.accepted.y_D_target, loop.accepted.x_B_target)
            self.previous_accepted = target
            return target, loop.accepted.rationale
        if self.previous_accepted is not None:
            self.escalations += 1
            return self.previous_accepted, "escalated: re-emitting the last accepted target"
        return None, "critic loop limit: nothing accepted to escalate to"
