"""Per-model-family request options and pinned sampling (SPEC §8.7).

A family is chosen by model-id prefix (or named explicitly). It fixes the sampling
(temperature, top_p, max tokens with reasoning off / on) and how reasoning is toggled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from .errors import ReasoningNotSupportedError, UnknownReasoningProtocolError

__all__ = ["FAMILIES", "ModelFamily", "Sampling", "family_for"]


@dataclass(frozen=True, kw_only=True)
class Sampling:
    """A sampling setting that overrides a family's pin (the DoE's factors, SPEC §8.7).

    Attributes:
        temperature, top_p: sent as given.
        reasoning_budget: ``None`` = reasoning off in every round; N = reasoning on in every
            round with a budget of N tokens, mapped onto the family's protocol.
    """

    temperature: float
    top_p: float
    reasoning_budget: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.temperature <= 2.0:
            raise ValueError(f"temperature must be in [0, 2], got {self.temperature}")
        if not 0.0 < self.top_p <= 1.0:
            raise ValueError(f"top_p must be in (0, 1], got {self.top_p}")
        if self.reasoning_budget is not None and self.reasoning_budget < 1:
            raise ValueError(f"reasoning budget must be ≥ 1, got {self.reasoning_budget}")

    @property
    def label(self) -> str:
        """``T=0.3_p=0.95_R=off`` / ``R=on1024`` (the reference's cell-id factors)."""
        r = "off" if self.reasoning_budget is None else f"on{self.reasoning_budget}"
        return f"T={self.temperature:g}_p={self.top_p:g}_R={r}"

    @classmethod
    def parse(cls, label: str) -> Sampling:
        try:
            parts = dict(kv.split("=", 1) for kv in label.split("_"))
            r = parts["R"]
            budget = None if r == "off" else int(r.removeprefix("on"))
            return cls(
                temperature=float(parts["T"]), top_p=float(parts["p"]), reasoning_budget=budget
            )
        except (KeyError, ValueError) as exc:
            raise ValueError(
                f"sampling {label!r}: use T=<t>_p=<p>_R=off|on<budget>, e.g. T=0.3_p=0.95_R=off"
                f" ({exc})"
            ) from None


@dataclass(frozen=True, kw_only=True)
class ModelFamily:
    """Request options of one model family.

    Attributes:
        name: family label recorded in manifests.
        prefixes: model-id prefixes that select it.
        protocol: ``"none"`` (no reasoning toggle), ``"marker"`` ("/no_think " prefix on the
            system prompt when off), ``"nemotron"`` or ``"deepseek"`` (chat_template_kwargs).
        temperature, top_p: pinned sampling.
        max_tokens: (reasoning off, reasoning on).
        json_schema: send ``response_format`` with the proposal's JSON schema.
        rationale_max_chars: the schema's ``maxLength`` on the rationale (``None``: no cap);
            a grammar-constrained server then cannot spend its budget on prose.
    """

    name: str
    prefixes: tuple[str, ...]
    protocol: Literal["none", "marker", "nemotron", "deepseek"]
    temperature: float
    top_p: float = 0.95
    max_tokens: tuple[int, int] = (512, 4096)
    json_schema: bool = False
    rationale_max_chars: int | None = None

    def extra_body(self, *, reasoning: bool) -> dict:
        """Protocol fields merged at the top level of the request body (reasoning on: a
        budget of 4096 tokens)."""
        if reasoning and self.has_reasoning_switch:
            return self.reasoning_body(4096)
        if self.protocol == "nemotron":
            return {"chat_template_kwargs": {"enable_thinking": False}, "reasoning_budget": 0}
        if self.protocol == "deepseek":
            return {"chat_template_kwargs": {"thinking": False}}
        return {}

    @property
    def has_reasoning_switch(self) -> bool:
        return self.protocol != "none"

    def reasoning_body(self, budget: int) -> dict:
        """Protocol fields for reasoning on with a budget of ``budget`` tokens (DeepSeek has
        efforts, not budgets: ≤ 1024 → "medium", more → "high")."""
        if not self.has_reasoning_switch:
            raise ReasoningNotSupportedError(
                f"family {self.name!r} has no reasoning switch: a reasoning-on sampling "
                "setting cannot run on it (keep R=off)"
            )
        if self.protocol == "nemotron":
            return {"chat_template_kwargs": {"enable_thinking": True}, "reasoning_budget": budget}
        if self.protocol == "deepseek":
            effort = "medium" if budget <= 1024 else "high"
            return {"chat_template_kwargs": {"thinking": True, "reasoning_effort": effort}}
        return {}  # marker: reasoning is on when the "/no_think" prefix is absent

    def system_prefix(self, *, reasoning: bool) -> str:
        return "/no_think " if (self.protocol == "marker" and not reasoning) else ""


FAMILIES: dict[str, ModelFamily] = {
    f.name: f
    for f in (
        ModelFamily(
            name="nemotron-49b",
            prefixes=("nvidia/llama-3.3-nemotron-super-",),
            protocol="marker",
            temperature=0.6,
        ),
        # the Nemotron-120B DoE pin (ADR-011): T = 0.3, reasoning budget 4096 on revise rounds
        ModelFamily(
            name="nemotron-120b",
            prefixes=("nvidia/nemotron-3-super-",),
            protocol="nemotron",
            temperature=0.3,
        ),
        # the paper's headline stack, direct and through OpenRouter
        ModelFamily(
            name="deepseek-v4",
            prefixes=("deepseek-ai/deepseek-v4-", "deepseek/deepseek-v4-"),
            protocol="deepseek",
            temperature=1.0,
            max_tokens=(8192, 8192),
        ),
        # the embedded default: greedy and schema-constrained, so a run is reproducible
        ModelFamily(
            name="smollm2",
            prefixes=("smollm2",),
            protocol="none",
            temperature=0.0,
            top_p=1.0,
            max_tokens=(160, 160),
            json_schema=True,
            rationale_max_chars=60,
        ),
        # any other OpenAI-compatible model, by explicit choice only
        ModelFamily(
            name="generic", prefixes=(), protocol="none", temperature=0.7, max_tokens=(512, 2048)
        ),
    )
}


def family_for(model: str, family: str | None = None) -> ModelFamily:
    """The named family, or the one whose prefix matches ``model``."""
    if family is not None:
        try:
            return FAMILIES[family]
        except KeyError:
            raise UnknownReasoningProtocolError(
                f"unknown model family {family!r}; valid: {', '.join(FAMILIES)}"
            ) from None
    for fam in FAMILIES.values():
        if any(model.lower().startswith(p) for p in fam.prefixes):
            return fam
    raise UnknownReasoningProtocolError(
        f"model {model!r} matches no known family; pass family= one of {', '.join(FAMILIES)} "
        '("generic" for any OpenAI-compatible model)'
    )
