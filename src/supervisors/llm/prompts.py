"""Versioned, hashed prompt texts and the observation line (SPEC §8.2–8.3).

``v1`` carries the paper's fixed prompt content: five instructions and nothing about the
operator specification, how IAE is scored, or the plant. ``v2_disambiguated`` is ``v1`` plus
exactly one appended instruction that resolves "minimise IAE" toward holding the spec.

The revision prompts (the gate's feedback lever, :data:`REVISION_PROMPTS`) are appended to the
cycle's observation line when the gate blocks a proposal: ``r1`` states the gate's verdict
(the violated constraint, its first-violation time, the worst margin and the fork's predicted
y_D and x_B at 5, 15 and 30 min); ``r1_blind`` says only that the proposal was blocked (the
ablation: what a revision gets without the verdict). Each is hashed like the system prompts.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

__all__ = [
    "PROMPTS",
    "REVISION_PROMPTS",
    "V2_ADDITION",
    "PromptVersion",
    "RevisionPrompt",
    "get_prompt",
    "get_revision_prompt",
    "observation_text",
]


@dataclass(frozen=True)
class PromptVersion:
    """A system prompt of the Optimizer by name (``v1``, the paper's; ``v2_disambiguated``)."""

    name: str
    system: str

    @property
    def sha256(self) -> str:
        """The prompt text's SHA-256 (hex), recorded in every cycle record."""
        return hashlib.sha256(self.system.encode()).hexdigest()


_V1 = (
    "You are the supervisory layer of a binary distillation column. "
    "Your task is to choose the composition setpoints y_D_target (distillate) and "
    "x_B_target (bottoms) that minimise the integrated absolute error (IAE) of the column "
    "under disturbances. "
    "Respect the bounds 0 <= y_D_target <= 1 and 0 <= x_B_target <= 1. "
    "y_D_target must be greater than x_B_target. "
    "Answer with one JSON object whose keys are exactly y_D_target, x_B_target and rationale."
)
#: The one instruction v2 appends to v1 (the paper gives its intent, not its words).
V2_ADDITION = (
    " Minimising IAE means holding the operator specification y_D = 0.99 and x_B = 0.01, "
    "not following the measured compositions when a disturbance moves them."
)

PROMPTS: dict[str, PromptVersion] = {
    "v1": PromptVersion("v1", _V1),
    "v2_disambiguated": PromptVersion("v2_disambiguated", _V1 + V2_ADDITION),
}


def get_prompt(name: str) -> PromptVersion:
    """The prompt named ``name`` (a key of :data:`PROMPTS`); an unknown name is a
    ``ValueError`` listing the valid ones."""
    try:
        return PROMPTS[name]
    except KeyError:
        raise ValueError(f"unknown prompt {name!r}; valid: {', '.join(PROMPTS)}") from None


def observation_text(report: dict, history: list[dict] | None = None) -> str:
    """The user message: one line of measurements, then (optionally) recent cycles."""
    r = report
    line = (
        f"cycle {r['cycle']}, t = {r['t_min']:.1f} min: y_D = {r['y_D']:.4f}, "
        f"x_B = {r['x_B']:.4f}, LT = {r['LT']:.3f}, VB = {r['VB']:.3f}, F = {r['F']:.3f}, "
        f"zF = {r['zF']:.3f}, qF = {r['qF']:.3f}, IAE so far = {r['iae']:.4f} "
        "mole-fraction·min"
    )
    if history:
        past = "; ".join(
            f"cycle {h['cycle']}: targets ({h['y_D_target']:.4f}, {h['x_B_target']:.4f}) -> "
            f"y_D = {h['y_D_after']:.4f}, x_B = {h['x_B_after']:.4f}"
            for h in history
        )
        line += f"\nrecent cycles: {past}"
    return line


@dataclass(frozen=True)
class RevisionPrompt:
    """A versioned revision request: ``template`` (hashed) is filled from a gate verdict
    (:class:`gate.records.GateVerdict`); ``states_verdict`` whether it tells the reason."""

    name: str
    template: str
    states_verdict: bool

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.template.encode()).hexdigest()

    def text(self, verdict) -> str:
        """The revision request for ``verdict``."""
        v = verdict
        p = v.proposal
        proposal = (
            "an invalid proposal"
            if p is None
            else f"y_D_target = {p[0]:.4f}, x_B_target = {p[1]:.4f}"
        )
        first = (
            "at no time it could complete"
            if v.first_violation_min is None
            else f"first at t = {v.first_violation_min:.2f} min"
        )
        margin = "n/a" if v.worst_margin is None else f"{v.worst_margin:+.2e}"
        predicted = "; ".join(
            f"t = {t:g} min: y_D = {y:.4f}, x_B = {x:.4f}" for t, y, x in v.predicted
        )
        return self.template.format(
            proposal=proposal,
            horizon=f"{v.horizon_min:g}",
            constraint=v.trigger,
            description=v.description,
            first=first,
            margin=margin,
            predicted=predicted or "not available",
        )


_R1 = (
    "The safety gate blocked your proposal {proposal}. Its {horizon}-min simulation of the "
    "column holding that proposal violates the constraint {constraint} ({description}) "
    "{first}; worst margin {margin} (negative: beyond the bound). Predicted with your "
    "proposal held: {predicted}. Propose revised y_D_target and x_B_target that keep every "
    "constraint, as one JSON object with keys y_D_target, x_B_target and rationale."
)
_R1_BLIND = (
    "The safety gate blocked your proposal {proposal}. Propose revised y_D_target and "
    "x_B_target, as one JSON object with keys y_D_target, x_B_target and rationale."
)

#: the revision prompts by name: ``r1`` states the gate's verdict, ``r1_blind`` only that the
#: proposal was blocked (the control: without the verdict a revision should not succeed)
REVISION_PROMPTS: dict[str, RevisionPrompt] = {
    "r1": RevisionPrompt("r1", _R1, True),
    "r1_blind": RevisionPrompt("r1_blind", _R1_BLIND, False),
}


def get_revision_prompt(name: str) -> RevisionPrompt:
    """The revision prompt called ``name`` (:data:`REVISION_PROMPTS`); ``ValueError`` listing
    the valid names otherwise."""
    try:
        return REVISION_PROMPTS[name]
    except KeyError:
        raise ValueError(
            f"unknown revision prompt {name!r}; valid: {', '.join(REVISION_PROMPTS)}"
        ) from None
