"""Relay-feedback identification (Åström & Hägglund 1984) and PI tuning rules (SPEC §3.4–3.5).

The default C0 gains come from exactly this procedure: :func:`relay_test` on each loop at the
nominal steady state, then :func:`tyreus_luyben`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..model import IDX_XB, IDX_YD, ColumnAModel
from ..params import ColumnAParameters
from .batch_block import run_ticks
from .closed_loop import ControllerState, LoopParams, TickSettings, loop_vector

__all__ = [
    "RelayResult",
    "RelaySettings",
    "c0_gains_from_relay",
    "relay_test",
    "simc",
    "simplified_decoupler",
    "tyreus_luyben",
]


@dataclass(frozen=True, kw_only=True)
class RelaySettings:
    """Relay experiment settings (SPEC §3.4: the shootout used d = 0.5, h = 5e-3, 400 min).

    Attributes:
        amplitude: relay half-amplitude d, kmol/min.
        hysteresis: symmetric band h, mole fraction. Small h locks onto the ~2-min hydraulic
            tail; 5e-3 engages the ~11-min composition mode.
        duration_min: experiment length.
        tick: regulatory tick of the relay (0.1 min, ZOH).
    """

    amplitude: float = 0.5
    hysteresis: float = 5e-3
    duration_min: float = 400.0
    tick: TickSettings = TickSettings(dt_min=0.1, substeps=4)


@dataclass(frozen=True, kw_only=True)
class RelayResult:
    """Ultimate gain Ku ((kmol/min)/mole fraction), period Pu (min), amplitude a."""

    loop: str
    Ku: float
    Pu: float
    a: float
    t: np.ndarray
    y: np.ndarray


def _run_relay(model: ColumnAModel, x0: np.ndarray, loop: str, s: RelaySettings):
    p: ColumnAParameters = model.params
    idx, sign = (IDX_YD, 1.0) if loop == "top" else (IDX_XB, -1.0)
    sp = float(x0[idx])
    hold = LoopParams()  # zero gains: the block holds the MVs we put in its integral state
    n = int(round(s.duration_min / s.tick.dt_min))
    x, r = np.array(x0, float), 1.0
    t, y = np.empty(n), np.empty(n)
    for k in range(n):
        e = sp - x[idx]
        if r > 0 and e < -s.hysteresis:
            r = -1.0
        elif r < 0 and e > s.hysteresis:
            r = 1.0
        mv = (
            (p.L0 + sign * r * s.amplitude, p.V0)
            if loop == "top"
            else (p.L0, p.V0 + sign * r * s.amplitude)
        )
        z = ControllerState(
            v=mv, e_prev=(0.0, 0.0), limiter=(0.0, 0.0), filtered=(0.0, 0.0)
        ).as_array()
        pv = loop_vector(req=(0.0, 0.0), feed=(p.F0, 0.5, p.qF0), loops=hold, dt_min=s.tick.dt_min)
        out = run_ticks(model, s.tick, x[None], z[None], pv[None], 1)
        if out.errors[0] is not None:
            raise out.errors[0]
        x = out.x[0]
        t[k], y[k] = (k + 1) * s.tick.dt_min, x[idx]
    return t, y - sp


def _extract(t: np.ndarray, dev: np.ndarray, d: float) -> tuple[float, float, float]:
    """Ku, Pu, a from the last three full periods (same-direction zero crossings)."""
    s = np.sign(dev)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    if len(idx) == 0:  # never crossed: no period at all
        raise RuntimeError("relay did not reach a sustained oscillation (no zero crossing)")
    cross = t[idx] - dev[idx] * (t[idx + 1] - t[idx]) / (dev[idx + 1] - dev[idx])
    rising = dev[idx + 1] > dev[idx]
    same = cross[rising == rising[-1]]
    if len(same) < 4:
        raise RuntimeError("relay did not reach a sustained oscillation (< 4 periods)")
    last4 = same[-4:]
    Pu = float(np.mean(np.diff(last4)))
    window = t >= last4[0]
    a = float((dev[window].max() - dev[window].min()) / 2)
    return 4 * d / (math.pi * a), Pu, a


def relay_test(
    model: ColumnAModel,
    x0: np.ndarray,
    *,
    loop: Literal["top", "bottom"],
    settings: RelaySettings | None = None,
) -> RelayResult:
    """Replace one composition loop by a relay (other MV at nominal, level loops closed)."""
    if loop not in ("top", "bottom"):
        raise ValueError(f"loop must be 'top' or 'bottom', got {loop!r}")
    s = settings or RelaySettings()
    t, dev = _run_relay(model, x0, loop, s)
    Ku, Pu, a = _extract(t, dev, s.amplitude)
    return RelayResult(loop=loop, Ku=Ku, Pu=Pu, a=a, t=t, y=dev)


def tyreus_luyben(Ku: float, Pu: float) -> tuple[float, float]:
    """Tyreus–Luyben PI: (Kp, Ti) = (Ku/3.2, 2.2·Pu)."""
    return Ku / 3.2, 2.2 * Pu


def simc(k: float, tau: float, tau_c: float, theta: float = 0.0) -> tuple[float, float]:
    """SIMC PI for a first-order-plus-deadtime model: Kp = τ/(|k|(τc+θ)), Ti = min(τ, 4(τc+θ))."""
    return tau / (abs(k) * (tau_c + theta)), min(tau, 4 * (tau_c + theta))


def simplified_decoupler(G: np.ndarray) -> np.ndarray:
    """Static decoupler [[1, −G12/G11], [−G21/G22, 1]] for a 2×2 gain matrix (SPEC §3.5)."""
    return np.array([[1.0, -G[0, 1] / G[0, 0]], [-G[1, 0] / G[1, 1], 1.0]])


def c0_gains_from_relay(
    model: ColumnAModel, x0: np.ndarray, settings: RelaySettings | None = None
) -> dict:
    """Relay both loops at ``x0`` and apply Tyreus–Luyben; returns Kp, Ti and the relay data."""
    top = relay_test(model, x0, loop="top", settings=settings)
    bot = relay_test(model, x0, loop="bottom", settings=settings)
    (kt, tt), (kb, tb) = tyreus_luyben(top.Ku, top.Pu), tyreus_luyben(bot.Ku, bot.Pu)
    return {"Kp": (kt, kb), "Ti": (tt, tb), "top": top, "bottom": bot}
