"""The gate's decision record (its accounting lives in :mod:`gate.accounting`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

__all__ = ["INVALID_PROPOSAL", "GateDecision", "gate_summary"]

INVALID_PROPOSAL = "invalid_proposal"


@dataclass(frozen=True, kw_only=True)
class GateDecision:
    """One proposal and what the gate did with it (deterministic: no wall-clock times).

    ``verdict`` is ``"admit"``, ``"block"`` or ``"fatal"`` (blocked with nothing to
    substitute: the episode ends). ``no_op`` marks a block whose substitute equals the
    proposal (the plant receives what was proposed anyway). ``shadow_*`` hold the
    counterfactual under the scenario's true future feed, when the shadow lever is on.
    ``relative_admit`` marks an admission by the relative rule (the fork violated ``trigger``
    but no constraint worse than holding the applied setpoints would).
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
    relative_admit: bool = False

    @property
    def blocked(self) -> bool:
        return self.verdict in ("block", "fatal")

    def to_dict(self) -> dict:
        """The decision as plain values (what ``asdict`` gives, built directly: the fields
        are scalars, tuples and flat dicts, and this runs for every row of every step)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["margins"] = dict(self.margins)
        d["first_violation_min"] = dict(self.first_violation_min)
        return d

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
    """The gate's accounting of ``decisions`` (see :mod:`gate.accounting`)."""
    from .accounting import gate_accounting

    return gate_accounting(decisions)
