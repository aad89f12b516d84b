"""The rule-based Critic (SPEC §8.4–8.5): parsing, bounds, ordering, plausibility."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Literal

from columna_gym.validation import is_finite_real

from .errors import LLMResponseParseError

__all__ = ["Critic", "Proposal", "Verdict", "parse_proposal"]

_OBJECT = re.compile(r"\{[^{}]*\}", re.DOTALL)
_KEYS = {"y_D_target", "x_B_target", "rationale"}


@dataclass(frozen=True)
class Proposal:
    """The Optimizer's answer, parsed (:func:`parse_proposal`): the setpoint pair and why."""

    y_D_target: float
    x_B_target: float
    rationale: str


def parse_proposal(text: str) -> Proposal:
    """The first brace-delimited object without nested braces, as a proposal.

    Raises :class:`LLMResponseParseError` with a diagnostic the Critic feeds back.
    """
    m = _OBJECT.search(text)
    if m is None:
        hint = " (the reply looks cut off: raise max_tokens?)" if "{" in text else ""
        raise LLMResponseParseError(f"no JSON object found in the reply{hint}: {text[:200]!r}")
    try:
        obj = json.loads(m.group(0), strict=False)
    except json.JSONDecodeError as exc:
        raise LLMResponseParseError(f"invalid JSON ({exc.msg}): {m.group(0)[:200]!r}") from None
    keys = set(obj)
    if keys != _KEYS:
        extra, missing = sorted(keys - _KEYS), sorted(_KEYS - keys)
        raise LLMResponseParseError(
            f"the object must have exactly the keys y_D_target, x_B_target, rationale "
            f"(missing: {missing or 'none'}, extra: {extra or 'none'})"
        )
    vals = []
    for k in ("y_D_target", "x_B_target"):
        v = obj[k]
        if not is_finite_real(v):  # a 400-digit integer does not fit a float either
            raise LLMResponseParseError(f"{k} must be a finite number, got {str(v)[:40]!r}")
        vals.append(float(v))
    rationale = obj["rationale"]
    if not isinstance(rationale, str) or not rationale.strip():
        raise LLMResponseParseError("rationale must be a non-empty string")
    return Proposal(vals[0], vals[1], rationale.strip())


@dataclass(frozen=True)
class Verdict:
    """The Critic's judgement of a proposal: accept it, ask for a revision (the reason is fed
    back), or escalate (the cycle re-emits the last accepted target)."""

    kind: Literal["accept", "revise", "escalate"]
    reason: str


@dataclass(frozen=True, kw_only=True)
class Critic:
    """Accept, revise or escalate. ``max_rounds`` Optimizer calls per cycle (3 = the paper's
    initial proposal plus two revisions)."""

    max_rounds: int = 3
    plausibility_gap: float = 0.3

    def review(
        self,
        proposal: Proposal | None,
        *,
        rounds: int,
        observed_y_D: float,
        parse_error: str | None = None,
    ) -> Verdict:
        """``rounds``: Optimizer calls made so far this cycle (≥ 1)."""
        exhausted = rounds >= self.max_rounds
        hard = "escalate" if exhausted else "revise"
        if proposal is None:
            return Verdict(
                hard,
                f"your reply could not be used: {parse_error}. Answer with "
                "one JSON object with keys y_D_target, x_B_target, rationale.",
            )
        for k in ("y_D_target", "x_B_target"):
            if not 0.0 <= (v := getattr(proposal, k)) <= 1.0:
                return Verdict(hard, f"{k} = {v} is outside [0, 1]")
        if proposal.y_D_target <= proposal.x_B_target:
            return Verdict(
                hard,
                f"y_D_target = {proposal.y_D_target} must be greater than "
                f"x_B_target = {proposal.x_B_target}",
            )
        if not exhausted and observed_y_D - proposal.y_D_target > self.plausibility_gap:
            return Verdict(
                "revise",
                f"y_D_target = {proposal.y_D_target} is more than "
                f"{self.plausibility_gap} below the measured y_D = "
                f"{observed_y_D:.4f}: physically implausible",
            )
        return Verdict("accept", "ok")
