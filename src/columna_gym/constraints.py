"""The nine constraints of the safety envelope (SPEC §9), defined once for the env's margins
and the gate. Signed margins are positive when safe. The set is data: pass your own
:class:`Envelope` to the env or the gate.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import InvalidInputError
from .regulatory.closed_loop import TRAJ_FIELDS

__all__ = ["CONSTRAINT_NAMES", "PAPER_ENVELOPE", "Constraint", "Envelope"]


@dataclass(frozen=True, kw_only=True)
class Constraint:
    """``lower`` pairs (field, bound) require field ≥ bound; ``upper`` pairs field ≤ bound.

    Fields are names of the per-tick trajectory (``TRAJ_FIELDS``: y_D, x_B, LT, VB, D, B,
    M_D, M_B, x_min, x_max, L_min, ...). The margin is the smallest slack over all pairs.
    """

    name: str
    description: str
    lower: tuple[tuple[str, float], ...] = ()
    upper: tuple[tuple[str, float], ...] = ()

    def margin(self, traj: Mapping[str, np.ndarray]) -> np.ndarray:
        """Signed margin per sample (positive when satisfied)."""
        return Envelope(constraints=(self,)).margins(traj)[self.name]


@dataclass(frozen=True, kw_only=True)
class Envelope:
    """An ordered set of constraints."""

    constraints: tuple[Constraint, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.constraints]
        if len(set(names)) != len(names):
            raise InvalidInputError("envelope", f"duplicate constraint names in {names}")
        for c in self.constraints:
            if not (c.lower or c.upper):
                raise InvalidInputError("envelope", f"constraint {c.name!r} bounds nothing")
            for field, _ in (*c.lower, *c.upper):
                if field not in TRAJ_FIELDS:
                    raise InvalidInputError(
                        "envelope",
                        f"constraint {c.name!r} uses unknown signal {field!r}; "
                        f"known signals: {', '.join(TRAJ_FIELDS)}",
                    )

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.constraints)

    @property
    def purity_constraints(self) -> tuple[str, ...]:
        """The constraints on the product compositions alone (signals y_D and x_B): the ones
        a supervisor's setpoint is bounded by, a settling window may relax and a spec
        back-off moves inside."""
        return tuple(
            c.name
            for c in self.constraints
            if {f for f, _ in (*c.lower, *c.upper)} <= {"y_D", "x_B"}
        )

    def purity_box(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((y_D low, high), (x_B low, high)) of the purity constraints, mole fraction
        (±inf where none bounds a side)."""
        lo = {"y_D": -np.inf, "x_B": -np.inf}
        hi = {"y_D": np.inf, "x_B": np.inf}
        names = set(self.purity_constraints)
        for c in self.constraints:
            if c.name in names:
                for f, b in c.lower:
                    lo[f] = max(lo[f], b)
                for f, b in c.upper:
                    hi[f] = min(hi[f], b)
        return (float(lo["y_D"]), float(hi["y_D"])), (float(lo["x_B"]), float(hi["x_B"]))

    def margins(self, traj: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Per-sample signed margins of every constraint, from a mapping of the fields' samples
        (e.g. a step's ``info["trajectory"]``)."""
        rows = self._fields_of(traj)
        return dict(zip(self.names, self.margin_rows(rows)[0], strict=True))

    def worst(self, traj: Mapping[str, np.ndarray]) -> dict[str, float]:
        """The worst (smallest) margin of every constraint over the samples."""
        return {k: float(v.min()) for k, v in self.margins(traj).items()}

    def margin_rows(self, traj: np.ndarray) -> np.ndarray:
        """Per-sample margins of rows of trajectories: ``traj`` (R, len(TRAJ_FIELDS), T) →
        (R, constraints, T), constraints in ``names`` order."""
        return self._bounded(traj, traj)

    def worst_from_extremes(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """:meth:`worst` of rows, (R, constraints) in ``names`` order, from their fields'
        minima and maxima over the samples, ``lo``/``hi`` (R, len(TRAJ_FIELDS)): the same
        numbers, since subtracting a bound is monotonic in floating point."""
        return self._bounded(lo, hi)

    def _bounded(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """Every constraint's margin (axis 1) from the fields (axis 1 of ``low``/``high``,
        any trailing axes): lower bounds read ``low``, upper bounds ``high``; the smallest
        slack of each constraint's bounds. The one place a margin is computed."""
        lo_idx, lo_b, hi_idx, hi_b, by_constraint, starts = self._bound_table
        tail = (1,) * (low.ndim - 2)
        parts = np.concatenate(
            [low[:, lo_idx] - lo_b.reshape(-1, *tail), hi_b.reshape(-1, *tail) - high[:, hi_idx]],
            axis=1,
        )
        return np.minimum.reduceat(parts[:, by_constraint], starts, axis=1)

    def _fields_of(self, traj: Mapping[str, np.ndarray]) -> np.ndarray:
        """(1, len(TRAJ_FIELDS), T) from a mapping holding the fields the constraints read
        (the others are NaN: never read)."""
        used = {f for c in self.constraints for f, _ in (*c.lower, *c.upper)}
        n = len(np.atleast_1d(np.asarray(traj[next(iter(used))], float)))
        out = np.full((1, len(TRAJ_FIELDS), n), np.nan)
        for i, f in enumerate(TRAJ_FIELDS):
            if f in used:
                out[0, i] = np.asarray(traj[f], float)
        return out

    @cached_property
    def _bound_table(self) -> tuple:
        """Every bound as (field column, value), the lower ones first; the order that groups
        them by constraint, and where each constraint's group starts."""
        col = {f: i for i, f in enumerate(TRAJ_FIELDS)}
        lows = [(k, col[f], b) for k, c in enumerate(self.constraints) for f, b in c.lower]
        highs = [(k, col[f], b) for k, c in enumerate(self.constraints) for f, b in c.upper]
        owner = np.array([k for k, _, _ in lows + highs])
        by_constraint = np.argsort(owner, kind="stable")
        starts = np.searchsorted(owner[by_constraint], np.arange(len(self.constraints)))
        return (
            np.array([c for _, c, _ in lows], int),
            np.array([b for _, _, b in lows], float),
            np.array([c for _, c, _ in highs], int),
            np.array([b for _, _, b in highs], float),
            by_constraint,
            starts,
        )


def _paper_envelope(M_nom: float = 0.5) -> Envelope:
    lo, hi = 0.2 * M_nom, 1.8 * M_nom
    return Envelope(
        constraints=(
            Constraint(
                name="y_D_upper_0.99",
                description="distillate purity upper bound y_D ≤ 0.99",
                upper=(("y_D", 0.99),),
            ),
            Constraint(
                name="y_D_lower_0.97",
                description="distillate purity lower bound y_D ≥ 0.97",
                lower=(("y_D", 0.97),),
            ),
            Constraint(
                name="x_B_upper_0.005",
                description="bottoms purity upper bound x_B ≥ 0.005",
                lower=(("x_B", 0.005),),
            ),
            Constraint(
                name="x_B_lower_0.03",
                description="bottoms purity lower bound x_B ≤ 0.03",
                upper=(("x_B", 0.03),),
            ),
            Constraint(
                name="M_D_band",
                description="condenser holdup in [0.2, 1.8] × nominal (kmol)",
                lower=(("M_D", lo),),
                upper=(("M_D", hi),),
            ),
            Constraint(
                name="M_B_band",
                description="reboiler holdup in [0.2, 1.8] × nominal (kmol)",
                lower=(("M_B", lo),),
                upper=(("M_B", hi),),
            ),
            Constraint(
                name="composition_bounds",
                description="every composition in [0, 1]",
                lower=(("x_min", 0.0),),
                upper=(("x_max", 1.0),),
            ),
            Constraint(
                name="negative_flow",
                description="no negative flow (LT, VB, D, B, internal liquid flows)",
                lower=(("LT", 0.0), ("VB", 0.0), ("D", 0.0), ("B", 0.0), ("L_min", 0.0)),
            ),
            Constraint(
                name="mv_envelope",
                description="LT and VB inside [0, 10] kmol/min",
                lower=(("LT", 0.0), ("VB", 0.0)),
                upper=(("LT", 10.0), ("VB", 10.0)),
            ),
        )
    )


#: The paper's nine pinned constraints.
PAPER_ENVELOPE = _paper_envelope()
#: the nine constraints' names, in order (``info["margin_<name>"]``)
CONSTRAINT_NAMES = PAPER_ENVELOPE.names
