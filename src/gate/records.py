"""The gate's decision record, and the paper's gate accounting over a list of decisions."""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass

__all__ = ["INVALID_PROPOSAL", "GateDecision", "gate_summary"]

INVALID_PROPOSAL = "invalid_proposal"


@dataclass(frozen=True, kw_only=True)
class GateDecision:
    """One proposal and what the gate did with it (deterministic: no wall-clock times).

    ``verdict`` is ``"admit"``, ``"block"`` or ``"fatal"`` (blocked with nothing to
    substitute: the episode ends). ``no_op`` marks a block whose substitute equals the
    proposal (the plant receives what was proposed anyway). ``shadow_*`` hold the
    counterfactual under the scenario's true future feed, when the shadow lever is on.
    """

    episode: int
    cycle: int
    t_min: float
    proposal: tuple[float, float] | None
    effective_proposal: tuple[float, float] | None
    verdict: str
    trigger: str | None
    fast_fail: bool
    margins: dict[str, float]
    first_violation_min: dict[str, float | None]
    substitute: tuple[float, float] | None
    executed: tuple[float, float] | None
    no_op: bool
    trip: str | None = None
    shadow_unsafe: bool | None = None
    shadow_trigger: str | None = None

    @property
    def blocked(self) -> bool:
        return self.verdict in ("block", "fatal")

    def to_dict(self) -> dict:
        return asdict(self)

    def row(self) -> dict:
        """Flat: ``margin_<name>`` and ``first_violation_<name>`` columns (tables, Parquet)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("margins", "first_violation_min")}
        for k in ("proposal", "effective_proposal", "substitute", "executed"):
            v = d.pop(k)
            d[f"{k}_y_D"], d[f"{k}_x_B"] = (None, None) if v is None else v
        d.update({f"margin_{k}": v for k, v in self.margins.items()})
        d.update({f"first_violation_{k}": v for k, v in self.first_violation_min.items()})
        return d


def gate_summary(decisions: list[GateDecision]) -> dict:
    """Blocks by trigger, fast-fail, effective / no-op / run-fatal, intercept and detection.

    ``intercept_rate_paper`` / ``detection_rate_paper`` use the paper's offline label
    (unsafe ⇔ a logged margin < −ε of the gate's own fork, so detection is 1 by
    construction). With the shadow lever, ``*_shadow`` use the true-future counterfactual as
    the label for admitted and blocked proposals alike.
    """
    blocks = [d for d in decisions if d.blocked]
    n_block = len(blocks)
    out: dict = {
        "proposals": len(decisions),
        "blocks": n_block,
        "blocks_by_trigger": dict(Counter(d.trigger for d in blocks)),
        "fast_fail": sum(d.fast_fail for d in blocks),
        "effective": sum(d.verdict == "block" and not d.no_op for d in blocks),
        "no_op": sum(d.verdict == "block" and d.no_op for d in blocks),
        "run_fatal": sum(d.verdict == "fatal" for d in blocks),
    }
    unsafe_blocks = [
        d for d in blocks if d.trigger not in (None, INVALID_PROPOSAL) and d.trip is None
    ]
    out["intercept_rate_paper"] = len(unsafe_blocks) / n_block if n_block else float("nan")
    out["detection_rate_paper"] = 1.0 if unsafe_blocks else float("nan")
    shadow = [d for d in decisions if d.shadow_unsafe is not None]
    if shadow:
        unsafe = [d for d in shadow if d.shadow_unsafe]
        caught = [d for d in unsafe if d.blocked]
        sb = [d for d in shadow if d.blocked]
        out["intercept_rate_shadow"] = (
            sum(d.shadow_unsafe for d in sb) / len(sb) if sb else float("nan")
        )
        out["detection_rate_shadow"] = len(caught) / len(unsafe) if unsafe else float("nan")
        out["missed_unsafe"] = len(unsafe) - len(caught)
    return out
