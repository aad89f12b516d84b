"""The gate's accounting: one definition, used by the gate's own summary and by the report.

Counts: proposals, admitted, blocks by trigger and by class, fast-fail blocks, effective vs
no-op blocks (a no-op block's substitute equals the proposal), run-fatal blocks, admissions
by the relative rule.

Rates are measured against the **shadow label**: a proposal is *unsafe* when its 30-min fork
under the scenario's true future feed (``CounterfactualGate(shadow=True)``) violates a
constraint (a margin below −ε). Then

* ``intercept_rate`` = #(blocked ∧ unsafe) / #blocked — how many blocks were warranted;
* ``detection_rate`` = #(blocked ∧ unsafe) / #unsafe — how many unsafe proposals were caught;
* ``false_negatives`` = #(admitted ∧ unsafe) — what the gate let through.

Only labelled decisions count; without a shadow label the rates are ``None`` ("no label"),
never a constant. The paper's offline label (unsafe ⇔ the gate's *own* fork violated), under
which detection is 1 by construction, is reported as ``paper_*`` and used in no decision.

Under the feedback lever a cycle may judge several proposals (rounds). Every round is a
proposal here: ``proposals``, ``admitted``, ``blocks`` and the shadow rates count them all;
what was *executed* (``effective``, ``no_op``, ``run_fatal``, ``fast_fail``) counts each
cycle's final decision, and ``revised_blocks`` the blocks answered by a revision (so
``blocks = effective + no_op + run_fatal + revised_blocks``). The acceptance metrics:

* ``acceptance_rate`` = admitted / proposals (every round); ``first_acceptance_rate`` =
  cycles whose first proposal was admitted / cycles;
* ``blocked_cycles``: cycles whose first proposal was blocked, each resolved by revision (a
  later round admitted), by the substitute (or a filter's projection, or the applied
  setpoints under ``hold_applied``) or not at all (run-fatal);
* ``rounds_per_block`` = revisions / blocked cycles; ``revision_stops`` why loops ended on a
  block;
* ``revised_admitted`` and ``revised_shadow_misses``: admitted revisions, and those the
  shadow label calls unsafe.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping

from .counterfactual import INTEGRATION_FAILURE, PAPER_TOLERANCE
from .records import BLOCKING_VERDICTS, INVALID_PROPOSAL

__all__ = [
    "BLOCK_CLASSES",
    "LABEL_DEFINITION",
    "audit_rows",
    "block_class",
    "gate_accounting",
    "is_blocked",
    "is_false_alarm",
    "is_labelled",
    "is_miss",
    "is_unsafe",
]

#: the classes a block falls in (:func:`block_class`), counted apart by :func:`gate_accounting`
BLOCK_CLASSES = ("constraint", "integration_failure", "invalid_proposal")
#: what the shadow label means, as the report states it
LABEL_DEFINITION = (
    "shadow label: unsafe when the proposal's 30-min fork under the scenario's true future "
    f"feed violates a constraint (margin < -{PAPER_TOLERANCE:g})"
)


def _d(x) -> Mapping:
    return x if isinstance(x, Mapping) else x.to_dict()


def block_class(trigger: str | None) -> str:
    """``constraint`` (a named constraint was violated in the fork), ``integration_failure``
    (the fork could not be integrated: blocked conservatively) or ``invalid_proposal``."""
    if trigger == INTEGRATION_FAILURE:
        return "integration_failure"
    if trigger == INVALID_PROPOSAL:
        return "invalid_proposal"
    return "constraint"


def is_blocked(d: Mapping) -> bool:
    """A decision (as a dict) that blocked its proposal."""
    return d["verdict"] in BLOCKING_VERDICTS


def is_labelled(d: Mapping) -> bool:
    """A decision whose proposal carries the shadow label."""
    return d.get("shadow_unsafe") is not None


def is_unsafe(d: Mapping) -> bool:
    """A decision whose proposal the shadow label calls unsafe."""
    return bool(d.get("shadow_unsafe"))


def is_miss(d: Mapping) -> bool:
    """An admitted proposal the shadow label calls unsafe: a false negative."""
    return d["verdict"] == "admit" and is_unsafe(d)


def is_false_alarm(d: Mapping) -> bool:
    """A blocked proposal the shadow label calls safe: a false positive."""
    return is_blocked(d) and is_labelled(d) and not is_unsafe(d)


def _rate(num: int, den: int) -> float | None:
    return num / den if den else None


def audit_rows(decisions: Iterable) -> list[Mapping]:
    """Every judged proposal of ``decisions`` (one per cycle) as dicts, the earlier rounds of
    a feedback loop before their cycle's final decision."""
    out = []
    for x in decisions:
        d = _d(x)
        out += [_d(r) for r in d.get("revisions") or ()]
        out.append(d)
    return out


def _superseded(d: Mapping) -> bool:
    return d.get("revision_stop") == "revised"


def gate_accounting(decisions: Iterable) -> dict:
    """The accounting of ``decisions`` (:class:`~gate.records.GateDecision` or their dicts,
    one per cycle; a feedback loop's earlier rounds ride on its final decision)."""
    finals = [_d(x) for x in decisions]
    ds = audit_rows(finals)
    blocked = [d for d in ds if is_blocked(d)]
    executed = [d for d in finals if is_blocked(d)]
    admitted = [d for d in ds if d["verdict"] == "admit"]
    labelled = [d for d in ds if is_labelled(d)]
    unsafe = [d for d in labelled if is_unsafe(d)]
    lab_blocked = [d for d in labelled if is_blocked(d)]
    caught = [d for d in lab_blocked if is_unsafe(d)]
    # the paper's label: the gate's own fork violated a named constraint
    own_unsafe = [d for d in blocked if block_class(d["trigger"]) == "constraint"]
    return {
        "proposals": len(ds),
        "admitted": len(admitted),
        "blocks": len(blocked),
        "blocks_by_trigger": dict(Counter(d["trigger"] for d in blocked)),
        "blocks_by_class": {
            k: sum(block_class(d["trigger"]) == k for d in blocked) for k in BLOCK_CLASSES
        },
        "fast_fail": sum(bool(d["fast_fail"]) for d in executed),
        "effective": sum(d["verdict"] == "block" and not d["no_op"] for d in executed),
        "no_op": sum(d["verdict"] == "block" and bool(d["no_op"]) for d in executed),
        "run_fatal": sum(d["verdict"] == "fatal" for d in executed),
        "revised_blocks": sum(map(_superseded, blocked)),
        "relative_admits": sum(bool(d.get("relative_admit")) for d in admitted),
        "labelled": len(labelled),
        "unsafe": len(unsafe),
        "blocked_unsafe": len(caught),
        "blocked_labelled": len(lab_blocked),
        "false_negatives": sum(map(is_miss, ds)),
        "false_positives": sum(map(is_false_alarm, ds)),
        "intercept_rate": _rate(len(caught), len(lab_blocked)),
        "detection_rate": _rate(len(caught), len(unsafe)),
        "label": LABEL_DEFINITION if labelled else "no label (run the gate with shadow=True)",
        "paper_intercept_rate": _rate(len(own_unsafe), len(blocked)),
        "paper_detection_rate": 1.0 if own_unsafe else None,
        "paper_label": "the gate's own fork (detection is 1 by construction; not a measurement)",
        **_acceptance(finals, ds),
    }


def _acceptance(finals: list[Mapping], rows: list[Mapping]) -> dict:
    """The acceptance metrics (module docstring)."""
    first_blocked = [d for d in finals if is_blocked((d.get("revisions") or [d])[0])]
    revisions = [d for d in rows if d.get("revision", 0) > 0]
    revised_ok = [d for d in revisions if d["verdict"] == "admit"]
    admitted = sum(d["verdict"] == "admit" for d in rows)
    return {
        "cycles": len(finals),
        "acceptance_rate": _rate(admitted, len(rows)),
        "first_acceptance_rate": _rate(len(finals) - len(first_blocked), len(finals)),
        "blocked_cycles": len(first_blocked),
        "revisions": len(revisions),
        "rounds_per_block": _rate(len(revisions), len(first_blocked)),
        "resolved_by_revision": sum(d["verdict"] == "admit" for d in first_blocked),
        "resolved_by_substitute": sum(d["verdict"] == "block" for d in first_blocked),
        "unresolved_fatal": sum(d["verdict"] == "fatal" for d in first_blocked),
        "revision_stops": dict(
            Counter(d["revision_stop"] for d in finals if d.get("revision_stop"))
        ),
        "revised_admitted": len(revised_ok),
        "revised_labelled": sum(map(is_labelled, revised_ok)),
        "revised_shadow_misses": sum(map(is_unsafe, revised_ok)),
    }
