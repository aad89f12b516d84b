"""Versioned, hashed prompt texts and the observation line (SPEC §8.2–8.3).

``v1`` carries the paper's fixed prompt content: five instructions and nothing about the
operator specification, how IAE is scored, or the plant. ``v2_disambiguated`` is ``v1`` plus
exactly one appended instruction that resolves "minimise IAE" toward holding the spec.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

__all__ = ["PROMPTS", "V2_ADDITION", "PromptVersion", "get_prompt", "observation_text"]


@dataclass(frozen=True)
class PromptVersion:
    name: str
    system: str

    @property
    def sha256(self) -> str:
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
