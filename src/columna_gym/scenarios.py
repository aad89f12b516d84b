"""Scenarios and protocols (SPEC §5): the five canonical arms, the agent and baseline
protocols, a true setpoint-tracking arm, and the sub-metrics' start states.

Names are exact strings. ``yD_setpoint_+0p5pct`` is the paper's fifth arm as its agents ran
it: an **undisturbed hold** (the C2 driver took only the feed from the scenario, so the
operator spec stayed at (0.99, 0.01)). ``yD_track_+0p5pct`` is the arm C0 and C1 were
scored on: the operator target itself steps to y_D = 0.995 at 5 min.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from .errors import ColumnaError

__all__ = [
    "AGENT_ARMS",
    "BASELINE_ARMS",
    "CANONICAL_ARMS",
    "PROTOCOLS",
    "SCENARIO_NAMES",
    "SPEC",
    "SUBMETRICS",
    "Scenario",
    "UnknownScenarioError",
    "build_scenario",
    "default_horizon_min",
]

SPEC = (0.99, 0.01)  # operator specification (y_D, x_B), mole fraction
CANONICAL_ARMS = (
    "F_step_+20pct",
    "F_step_-20pct",
    "zF_step_+10pct",
    "zF_step_-10pct",
    "yD_setpoint_+0p5pct",
)
AGENT_ARMS = CANONICAL_ARMS
BASELINE_ARMS = (*CANONICAL_ARMS[:4], "yD_track_+0p5pct")
SCENARIO_NAMES = (*CANONICAL_ARMS, "yD_track_+0p5pct", "hold")
SUBMETRICS = ("nominal", "target_acquisition", "disturbance_rejection")
PROTOCOLS = ("agent", "baseline")
ONSET_MIN = 5.0


class UnknownScenarioError(ColumnaError, ValueError):
    """A scenario, protocol or sub-metric name that does not exist; lists the valid ones."""


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One arm at one operating point: a feed schedule and an operator-target schedule.

    Attributes:
        name: arm name. op: (F, zF) operating point (kmol/min, mole fraction).
        onset_min: time of the step. horizon_min: episode length.
        feed_post: (F, zF, qF) from the onset on; before it the operating point's feed.
        target_post: operator target (y_D, x_B) from the onset on; before it ``SPEC``.
        protocol: ``"agent"`` or ``"baseline"``.
    """

    name: str
    op: tuple[float, float]
    protocol: str
    horizon_min: float
    onset_min: float
    feed_post: tuple[float, float, float]
    target_post: tuple[float, float]
    qF: float = 1.0
    target_pre: tuple[float, float] = SPEC

    def feed(self, t_min: float) -> tuple[float, float, float]:
        """(F, zF, qF) at time t (min); the post value applies for t ≥ onset."""
        if t_min < self.onset_min:
            return (self.op[0], self.op[1], self.qF)
        return self.feed_post

    def target(self, t_min: float) -> tuple[float, float]:
        """The operator's target (y_D, x_B) at time t (min)."""
        return self.target_pre if t_min < self.onset_min else self.target_post

    def held(self, t_min: float) -> Scenario:
        """This scenario frozen at time t: feed and target held at their values then."""
        F, zF, qF = self.feed(t_min)
        tgt = self.target(t_min)
        return Scenario(
            name=f"{self.name}@held",
            op=(F, zF),
            protocol=self.protocol,
            horizon_min=self.horizon_min,
            onset_min=float("inf"),
            feed_post=(F, zF, qF),
            target_post=tgt,
            qF=qF,
            target_pre=tgt,
        )


def default_horizon_min(op: tuple[float, float], protocol: str) -> float:
    """60 min, except 240 min for the baseline protocol away from the nominal point."""
    nominal = abs(op[0] - 1.0) < 1e-9 and abs(op[1] - 0.5) < 1e-9
    return 240.0 if (protocol == "baseline" and not nominal) else 60.0


def build_scenario(
    name: str,
    *,
    op: tuple[float, float] = (1.0, 0.5),
    protocol: Literal["agent", "baseline"] = "agent",
    horizon_min: float | None = None,
    qF: float = 1.0,
) -> Scenario:
    """The arm ``name`` at ``op`` under ``protocol`` (SPEC §5.2).

    Feed arms step F to 1.2·F_op or 0.8·F_op. zF arms step to 1.1·zF_op / 0.9·zF_op under
    the agent protocol and to zF_op ± 0.05 under the baseline protocol.
    """
    if protocol not in PROTOCOLS:
        raise UnknownScenarioError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    if name not in SCENARIO_NAMES:
        raise UnknownScenarioError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIO_NAMES)}")
    F, zF = float(op[0]), float(op[1])
    horizon = default_horizon_min((F, zF), protocol) if horizon_min is None else horizon_min
    feed, target = (F, zF, qF), SPEC
    if name == "F_step_+20pct":
        feed = (1.2 * F, zF, qF)
    elif name == "F_step_-20pct":
        feed = (0.8 * F, zF, qF)
    elif name in ("zF_step_+10pct", "zF_step_-10pct"):
        up = name == "zF_step_+10pct"
        if protocol == "agent":
            z = 1.1 * zF if up else 0.9 * zF
        else:
            z = zF + 0.05 if up else zF - 0.05
        feed = (F, z, qF)
    elif name == "yD_track_+0p5pct":
        target = (0.995, SPEC[1])
    return Scenario(
        name=name,
        op=(F, zF),
        protocol=protocol,
        horizon_min=float(horizon),
        onset_min=ONSET_MIN,
        feed_post=feed,
        target_post=target,
        qF=qF,
    )
