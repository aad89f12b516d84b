"""What the gate executes instead of a blocked proposal, and how it may move proposals."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from columna_gym.constraints import PAPER_ENVELOPE
from columna_gym.validation import is_finite_real

from .errors import GateConfigurationError

__all__ = [
    "AUTO_BACKOFF",
    "Feedback",
    "LastAccepted",
    "RecoverTowardSpec",
    "Reviser",
    "SpecBackoff",
    "Substitute",
]

#: 1.5 × the largest steady offset of the ``paper_agent`` MPC above its y_D setpoint
#: (6.3e-4 under F −20 %, ``tests/test_paper_agent.py``), rounded up.
AUTO_BACKOFF = 1e-3


class Substitute(Protocol):
    """Chooses the setpoint to execute after a block; ``None`` when it has nothing."""

    name: str

    def __call__(
        self, *, last_accepted: tuple[float, float] | None, spec: tuple[float, float]
    ) -> tuple[float, float] | None: ...


class LastAccepted:
    """The paper's substitute: hold the last gate-accepted setpoint."""

    name = "last_accepted"

    def __call__(self, *, last_accepted, spec):
        return last_accepted


@dataclass(frozen=True)
class RecoverTowardSpec:
    """Steer back toward the (backed-off) spec: the last accepted setpoint moved by at most
    ``max_move`` (mole fraction) toward it, instead of holding a target a follower has
    ratcheted away. A substitute is not accepted: a run of blocks repeats the same one."""

    max_move: float = 0.005
    name: str = "recover_toward_spec"

    def __post_init__(self) -> None:
        if not (is_finite_real(self.max_move) and self.max_move > 0):
            raise GateConfigurationError(f"max_move={self.max_move!r}: a finite number > 0")

    def __call__(self, *, last_accepted, spec):
        if last_accepted is None:
            return None
        last, goal = np.asarray(last_accepted, float), np.asarray(spec, float)
        step = np.clip(goal - last, -self.max_move, self.max_move)
        return (float(last[0] + step[0]), float(last[1] + step[1]))


@dataclass(frozen=True)
class SpecBackoff:
    """Moves every proposal strictly inside the purity envelope by δ (mole fraction): y_D
    into [low + δ, high − δ] of its bounds, x_B likewise (default: the paper envelope's,
    y_D ∈ [0.97, 0.99], x_B ∈ [0.005, 0.03])."""

    delta: float = AUTO_BACKOFF
    y_D_bounds: tuple[float, float] = PAPER_ENVELOPE.purity_box()[0]
    x_B_bounds: tuple[float, float] = PAPER_ENVELOPE.purity_box()[1]

    def __call__(self, setpoint: tuple[float, float]) -> tuple[float, float]:
        d = self.delta
        y = min(max(setpoint[0], self.y_D_bounds[0] + d), self.y_D_bounds[1] - d)
        x = min(max(setpoint[1], self.x_B_bounds[0] + d), self.x_B_bounds[1] - d)
        return (float(y), float(x))


@dataclass(frozen=True, kw_only=True)
class Feedback:
    """The feedback lever: a blocked proposal goes back to the supervisor with the gate's
    verdict (:class:`~gate.records.GateVerdict`), which may revise it up to ``rounds`` times
    within the cycle; each revision is judged as a proposal. ``budget_s``: the wall time the
    cycle's revisions may take (None: no limit); the first revision is always asked, no
    later one starts past it. The lever's
    240 s keeps a cycle with its revisions inside the 5-min supervisory period; it binds only
    when the supervisor is slow, and then the records depend on the machine's speed."""

    rounds: int = 3
    budget_s: float | None = 240.0


@runtime_checkable
class Reviser(Protocol):
    """A supervisor that revises a blocked proposal from the gate's verdict: returns a new
    proposal (an action, as ``act`` returns) or None (no revision: the gate's substitute
    applies)."""

    def revise(self, proposal: Any, verdict: Any) -> Any: ...
