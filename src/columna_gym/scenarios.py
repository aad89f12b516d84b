"""Scenarios and protocols (SPEC §5): the five canonical arms, the agent and baseline
protocols, a true setpoint-tracking arm, and the sub-metrics' start states.

Beyond the paper's steps (``EXTRA_SCENARIOS``): a feed ramp, a drifting zF, a seeded
stochastic feed, a combined step, and custom scenarios from a small specification
(:func:`custom_scenario`). The feed is evaluated at the start of each 5-min step and held
through it, as the steps are.

Names are exact strings. ``yD_setpoint_+0p5pct`` is the paper's fifth arm as its agents ran
it: an **undisturbed hold** (the C2 driver took only the feed from the scenario, so the
operator spec stayed at (0.99, 0.01)). ``yD_track_+0p5pct`` is the arm C0 and C1 were
scored on: the operator target itself steps to y_D = 0.995 at 5 min.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import ColumnaError, InvalidInputError
from .spec import NOMINAL_OP, SPEC, STEP_MIN, is_nominal

__all__ = [
    "AGENT_ARMS",
    "BASELINE_ARMS",
    "CANONICAL_ARMS",
    "EXTRA_SCENARIOS",
    "F_MAX_KMOL_MIN",
    "PROTOCOLS",
    "SCENARIO_NAMES",
    "SPEC",
    "SUBMETRICS",
    "FeedProfile",
    "Scenario",
    "UnknownScenarioError",
    "build_scenario",
    "custom_scenario",
    "default_horizon_min",
]

CANONICAL_ARMS = (
    "F_step_+20pct",
    "F_step_-20pct",
    "zF_step_+10pct",
    "zF_step_-10pct",
    "yD_setpoint_+0p5pct",
)
AGENT_ARMS = CANONICAL_ARMS
BASELINE_ARMS = (*CANONICAL_ARMS[:4], "yD_track_+0p5pct")
#: Scenarios beyond the paper's steps (not arms of the paper's suites).
EXTRA_SCENARIOS = (
    "F_ramp_+20pct",  # F ramps linearly to 1.2·F over 30 min from the onset
    "zF_drift_+10pct",  # zF drifts linearly to 1.1·zF at the horizon
    "feed_stochastic",  # F and zF follow seeded AR(1) deviations, new values every 5 min
    "F_+20pct_zF_-10pct",  # both steps at the onset
)
SCENARIO_NAMES = (*CANONICAL_ARMS, "yD_track_+0p5pct", "hold", *EXTRA_SCENARIOS)
#: feed_stochastic: e_{k+1} = φ e_k + σ ε, relative to the operating point, clipped at ±CLIP
STOCHASTIC_AR = {"phi": 0.8, "sigma_F": 0.03, "sigma_zF": 0.01, "clip": 0.2}
SUBMETRICS = ("nominal", "target_acquisition", "disturbance_rejection")
PROTOCOLS = ("agent", "baseline")
ONSET_MIN = 5.0


class UnknownScenarioError(ColumnaError, ValueError):
    """A scenario, protocol or sub-metric name that does not exist; lists the valid ones."""


@dataclass(frozen=True, kw_only=True)
class FeedProfile:
    """A feed schedule by knots: from ``t_min[i]`` the feed is (``F[i]``, ``zF[i]``), held to
    the next knot (``interp="step"``) or interpolated linearly to it (``"linear"``); before
    the first knot the operating point's feed, after the last knot its value.
    ``target`` optionally gives the operator target's knots ((t, y_D, x_B), held)."""

    t_min: tuple[float, ...]
    F: tuple[float, ...]
    zF: tuple[float, ...]
    interp: str = "step"
    target: tuple[tuple[float, float, float], ...] = ()

    def feed(self, t: float, op: tuple[float, float]) -> tuple[float, float]:
        ts = self.t_min
        if not ts or t < ts[0]:
            return (op[0], op[1])
        i = int(np.searchsorted(ts, t, side="right")) - 1
        if self.interp == "linear" and i + 1 < len(ts):
            w = (t - ts[i]) / (ts[i + 1] - ts[i])
            return (
                self.F[i] + w * (self.F[i + 1] - self.F[i]),
                self.zF[i] + w * (self.zF[i + 1] - self.zF[i]),
            )
        return (self.F[i], self.zF[i])

    def target_at(self, t: float, default: tuple[float, float]) -> tuple[float, float]:
        out = default
        for tk, y, x in self.target:
            if t >= tk:
                out = (y, x)
        return out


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
    profile: FeedProfile | None = None

    def feed(self, t_min: float) -> tuple[float, float, float]:
        """(F, zF, qF) at time t (min); the post value applies for t ≥ onset."""
        if self.profile is not None:
            return (*self.profile.feed(t_min, self.op), self.qF)
        if t_min < self.onset_min:
            return (self.op[0], self.op[1], self.qF)
        return self.feed_post

    def target(self, t_min: float) -> tuple[float, float]:
        """The operator's target (y_D, x_B) at time t (min)."""
        if self.profile is not None and self.profile.target:
            return self.profile.target_at(t_min, self.target_pre)
        return self.target_pre if t_min < self.onset_min else self.target_post

    @property
    def constant_feed(self) -> bool:
        """Whether the feed never changes (a held scenario, or one with no disturbance)."""
        return self.profile is None and (
            not np.isfinite(self.onset_min) or self.feed_post == (*self.op, self.qF)
        )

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
    return 240.0 if (protocol == "baseline" and not is_nominal(op)) else 60.0


def build_scenario(
    name: str | dict,
    *,
    op: tuple[float, float] = NOMINAL_OP,
    protocol: Literal["agent", "baseline"] = "agent",
    horizon_min: float | None = None,
    qF: float = 1.0,
    rng: np.random.Generator | None = None,
) -> Scenario:
    """The arm ``name`` at ``op`` under ``protocol`` (SPEC §5.2), or one of
    ``EXTRA_SCENARIOS`` (``feed_stochastic`` draws its path from ``rng``), or a custom
    specification (a dict, see :func:`custom_scenario`).

    Feed arms step F to 1.2·F_op or 0.8·F_op. zF arms step to 1.1·zF_op / 0.9·zF_op under
    the agent protocol and to zF_op ± 0.05 under the baseline protocol.
    """
    if isinstance(name, dict):
        return custom_scenario(name, op=op, protocol=protocol, horizon_min=horizon_min, qF=qF)
    _check_protocol(protocol)
    if name not in SCENARIO_NAMES:
        raise UnknownScenarioError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIO_NAMES)}")
    F, zF = float(op[0]), float(op[1])
    horizon = default_horizon_min((F, zF), protocol) if horizon_min is None else horizon_min
    feed, target, profile = (F, zF, qF), SPEC, None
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
    elif name in EXTRA_SCENARIOS:
        profile = _extra_profile(name, (F, zF), float(horizon), rng)
        feed = (profile.F[-1], profile.zF[-1], qF)
    return Scenario(
        name=name,
        op=(F, zF),
        protocol=protocol,
        horizon_min=float(horizon),
        onset_min=ONSET_MIN,
        feed_post=feed,
        target_post=target,
        qF=qF,
        profile=profile,
    )


def _extra_profile(
    name: str, op: tuple[float, float], horizon: float, rng: np.random.Generator | None
) -> FeedProfile:
    F, zF = op
    t0 = ONSET_MIN
    if name == "F_ramp_+20pct":
        return FeedProfile(t_min=(t0, t0 + 30.0), F=(F, 1.2 * F), zF=(zF, zF), interp="linear")
    if name == "zF_drift_+10pct":
        end = max(horizon, t0 + STEP_MIN)
        return FeedProfile(t_min=(t0, end), F=(F, F), zF=(zF, 1.1 * zF), interp="linear")
    if name == "F_+20pct_zF_-10pct":
        return FeedProfile(t_min=(t0,), F=(1.2 * F,), zF=(0.9 * zF,))
    # feed_stochastic
    if rng is None:
        raise InvalidInputError("rng", "feed_stochastic draws its path from a seeded generator")
    ar = STOCHASTIC_AR
    n = max(1, math.ceil((horizon - t0) / STEP_MIN))
    eF = ez = 0.0
    ts, Fs, zs = [], [], []
    for k in range(n):
        eF = float(np.clip(ar["phi"] * eF + ar["sigma_F"] * rng.standard_normal(), -0.2, 0.2))
        ez = float(np.clip(ar["phi"] * ez + ar["sigma_zF"] * rng.standard_normal(), -0.2, 0.2))
        ts.append(t0 + k * STEP_MIN)
        Fs.append(F * (1 + eF))
        zs.append(zF * (1 + ez))
    return FeedProfile(t_min=tuple(ts), F=tuple(Fs), zF=tuple(zs))


_CUSTOM_KEYS = ("name", "F", "zF", "target", "interp", "relative")
#: the largest feed rate an operating point or a custom knot may set, kmol/min (10× nominal):
#: the observation's bound on F (a named arm moves F by 20 % at most around its op)
F_MAX_KMOL_MIN = 10.0


def _check_protocol(protocol) -> None:
    if protocol not in PROTOCOLS:
        raise UnknownScenarioError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")


def _knots(raw, key: str, width: int) -> list[tuple[float, ...]]:
    """A channel's knots ``[t_min, value...]`` (``width`` numbers each): finite, times >= 0
    and increasing, or a named error."""
    try:
        knots = [tuple(float(v) for v in k) for k in raw]
    except (TypeError, ValueError):
        knots = None
    if knots is None or any(len(k) != width for k in knots):
        raise InvalidInputError(f"scenario.{key}", f"knots of {width} numbers each, got {raw!r}")
    if not all(math.isfinite(v) for k in knots for v in k) or any(k[0] < 0 for k in knots):
        raise InvalidInputError(f"scenario.{key}", f"finite knots at times >= 0, got {raw!r}")
    if any(b[0] <= a[0] for a, b in itertools.pairwise(knots)):
        raise InvalidInputError(f"scenario.{key}", "knot times must be >= 0 and increasing")
    return knots


def custom_scenario(
    spec: dict,
    *,
    op: tuple[float, float] = NOMINAL_OP,
    protocol: str = "agent",
    horizon_min: float | None = None,
    qF: float = 1.0,
) -> Scenario:
    """A scenario from a small specification::

        {"name": "my_upset",                  # optional, default "custom"
         "F": [[5, 1.2], [30, 1.0]],          # knots [t_min, value]
         "zF": [[20, 0.9]],                   # each channel optional
         "interp": "step" | "linear",         # default "step"
         "relative": True,                    # values multiply the op's F / zF (default)
         "target": [[10, 0.985, 0.015]]}      # optional operator-target knots

    Channels are merged on the union of their knot times (a channel without a knot at a
    time keeps its value there: held, or interpolated under ``"linear"``).
    """
    if not isinstance(spec, dict):
        raise InvalidInputError("scenario", f"a custom scenario is a dict, got {spec!r}")
    _check_protocol(protocol)  # its horizon is the protocol's, as a named arm's
    unknown = sorted(set(spec) - set(_CUSTOM_KEYS))
    if unknown:
        raise InvalidInputError(
            "scenario", f"unknown keys {unknown} in a custom scenario; valid: {_CUSTOM_KEYS}"
        )
    interp = spec.get("interp", "step")
    if interp not in ("step", "linear"):
        raise InvalidInputError("scenario.interp", f"{interp!r}; valid: step, linear")
    rel = spec.get("relative", True)
    if not isinstance(rel, bool):  # "false" would read as True
        raise InvalidInputError("scenario.relative", f"True or False, got {rel!r}")
    F0, z0 = float(op[0]), float(op[1])
    chans = {}
    for key, base in (("F", F0), ("zF", z0)):
        knots = [(t, v * (base if rel else 1.0)) for t, v in _knots(spec.get(key, []), key, 2)]
        chans[key] = [(0.0, base), *knots] if not knots or knots[0][0] > 0 else knots
    for t, v in chans["F"]:
        if not (math.isfinite(v) and 0 < v <= F_MAX_KMOL_MIN):
            raise InvalidInputError(
                "scenario.F", f"F = {v!r} at t = {t:g} min not in (0, {F_MAX_KMOL_MIN:g}] kmol/min"
            )
    for t, v in chans["zF"]:
        if not (math.isfinite(v) and 0 < v < 1):
            raise InvalidInputError("scenario.zF", f"zF = {v!r} at t = {t:g} min not in (0, 1)")
    times = sorted({t for c in chans.values() for t, _ in c})

    def value(chan, t):
        ts = [k[0] for k in chan]
        vs = [k[1] for k in chan]
        if interp == "linear":
            return float(np.interp(t, ts, vs))
        return vs[int(np.searchsorted(ts, t, side="right")) - 1]

    target = _knots(spec.get("target", []), "target", 3)
    for _, y, x in target:
        if not (0 <= x < y <= 1):
            raise InvalidInputError("scenario.target", f"({y!r}, {x!r}): needs 0 <= x_B < y_D <= 1")
    profile = FeedProfile(
        t_min=tuple(times),
        F=tuple(value(chans["F"], t) for t in times),
        zF=tuple(value(chans["zF"], t) for t in times),
        interp=interp,
        target=tuple(target),
    )
    horizon = default_horizon_min((F0, z0), protocol) if horizon_min is None else horizon_min
    return Scenario(
        name=str(spec.get("name", "custom")),
        op=(F0, z0),
        protocol=protocol,
        horizon_min=float(horizon),
        onset_min=min(times[1:], default=ONSET_MIN),
        feed_post=(profile.F[-1], profile.zF[-1], qF),
        target_post=target[-1][1:] if target else SPEC,
        qF=qF,
        profile=profile,
    )
