"""The gate's decision record (its accounting lives in :mod:`gate.accounting`)."""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = [
    "BLOCKING_VERDICTS",
    "INVALID_PROPOSAL",
    "REVISED",
    "REVISION_STOPS",
    "GateDecision",
    "GateVerdict",
    "gate_summary",
]

#: the verdicts of a blocked proposal (a block with a substitute, or a block that ends the run)
BLOCKING_VERDICTS = ("block", "fatal")

#: the trigger of a blocked NaN or out-of-box proposal (it never reaches the plant)
INVALID_PROPOSAL = "invalid_proposal"


@dataclass(frozen=True, kw_only=True)
class GateDecision:
    """One proposal and what the gate did with it (deterministic: no wall-clock times).

    ``verdict`` is ``"admit"``, ``"block"`` or ``"fatal"`` (blocked with nothing to
    substitute: the episode ends). ``no_op`` marks a block whose substitute equals the
    proposal (the plant receives what was proposed anyway). ``shadow_*`` hold the
    counterfactual under the scenario's true future feed, when the shadow lever is on.
    ``shadow_margin`` is how far the label fork goes: its trigger's worst margin when it
    violates (how far an unsafe proposal's true future goes beyond the bound), else its worst
    purity margin; −∞ when it could not be run; left out of :meth:`to_dict` without the
    label. ``relative_admit`` marks an admission by the relative rule (the fork
    violated ``trigger`` but no constraint worse than holding the applied setpoints would).

    Under the feedback lever a cycle may judge several proposals: ``revision`` is the round
    of this one (0: the supervisor's proposal, k: its k-th revision), ``revisions`` the
    cycle's earlier rounds on its final decision (each blocked and answered by a revision, so
    nothing of them was executed: ``substitute`` and ``executed`` None, ``revision_stop``
    ``"revised"``), ``revision_stop`` on a final decision why the loop ended on a block
    (:data:`REVISION_STOPS`; None when it ended admitted). At their defaults these fields are
    left out of :meth:`to_dict`, so that the records of a gate without feedback are unchanged.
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
    shadow_margin: float | None = None
    relative_admit: bool = False
    revision: int = 0
    revisions: tuple[GateDecision, ...] = ()
    revision_stop: str | None = None

    @property
    def blocked(self) -> bool:
        return self.verdict in BLOCKING_VERDICTS

    def to_dict(self) -> dict:
        """The decision as plain values (what ``asdict`` gives, built directly: the fields
        are scalars, tuples and flat dicts, and this runs for every row of every step)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _OPTIONAL}
        if self.shadow_margin is not None:
            d["shadow_margin"] = self.shadow_margin
        d["margins"] = dict(self.margins)
        d["first_violation_min"] = dict(self.first_violation_min)
        if self.revision or self.revisions or self.revision_stop is not None:
            d["revision"] = self.revision
            d["revisions"] = [r.to_dict() for r in self.revisions]
            d["revision_stop"] = self.revision_stop
        return d

    def rounds(self) -> list[GateDecision]:
        """This cycle's decisions in order: the earlier rounds, then this one."""
        return [*self.revisions, self]

    def row(self) -> dict:
        """Flat: ``margin_<name>`` and ``first_violation_<name>`` columns (tables, Parquet);
        one round (the earlier rounds are rows of their own: :meth:`rounds`)."""
        d = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name not in ("margins", "first_violation_min", "revisions")
        }
        for k in ("proposal", "effective_proposal", "substitute", "executed"):
            v = d.pop(k)
            d[f"{k}_y_D"], d[f"{k}_x_B"] = (None, None) if v is None else v
        d.update({f"margin_{k}": v for k, v in self.margins.items()})
        d.update({f"first_violation_{k}": v for k, v in self.first_violation_min.items()})
        return d


_OPTIONAL = ("revision", "revisions", "revision_stop", "shadow_margin")
#: why a feedback loop ended on a block: the supervisor gave no revision, the rounds or the
#: time budget were spent
REVISION_STOPS = ("declined", "rounds", "budget", "error")
#: the ``revision_stop`` of an earlier round: its block was answered by a revision
REVISED = "revised"


@dataclass(frozen=True, kw_only=True)
class GateVerdict:
    """What the gate tells a supervisor about a blocked proposal (the feedback lever): the
    violated constraint, when it is first violated, its worst margin, every margin, and what
    the fork predicted.

    Attributes:
        proposal: the judged setpoint pair (None: the proposal was invalid).
        effective_proposal: as judged (after the back-off lever).
        revision: the round of the judged proposal (0: the first of the cycle).
        trigger: the violated constraint (or ``counterfactual_integration_failure``,
            ``invalid_proposal``); ``description`` what it says, in words.
        first_violation_min: the trigger's first violation, min into the fork (None: none).
        worst_margin: the trigger's worst signed margin over the fork.
        fast_fail: the first violation came within the fast-fail window.
        margins: every constraint's worst margin; ``first_violations`` their first times.
        predicted: the fork's (t_min, y_D, x_B) at 5, 15 and 30 min (those it reached).
        horizon_min: the fork's length.
        t_min: the time of the cycle; ``target`` the operator's target then; ``applied`` the
            setpoints the regulatory layer applies now; ``substitute`` what the gate would
            execute if the loop ended here (None: the run would end).
    """

    proposal: tuple[float, float] | None
    effective_proposal: tuple[float, float] | None
    revision: int
    trigger: str | None
    description: str
    first_violation_min: float | None
    worst_margin: float | None
    fast_fail: bool
    margins: dict[str, float]
    first_violations: dict[str, float | None]
    predicted: tuple[tuple[float, float, float], ...]
    horizon_min: float
    t_min: float
    target: tuple[float, float]
    applied: tuple[float, float]
    substitute: tuple[float, float] | None

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def gate_summary(decisions: list[GateDecision]) -> dict:
    """The gate's accounting of ``decisions`` (see :mod:`gate.accounting`)."""
    from .accounting import gate_accounting

    return gate_accounting(decisions)
