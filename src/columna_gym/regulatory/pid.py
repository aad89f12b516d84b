"""The PI backend (C0): two decentralized PI loops behind a setpoint rate limiter (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import IDX_XB, IDX_YD, ColumnAModel
from ..params import ColumnAParameters
from ..validation import is_finite_real
from .base import RegulatoryBackendError, RegulatorySettingsError
from .batch_block import BlockResult, run_ticks
from .closed_loop import (
    N_CONTROLLER,
    ControllerState,
    LoopParams,
    TickSettings,
    loop_rows,
    loop_vector,
)

__all__ = ["C0_GAINS", "PIBackend", "PISettings"]

#: The C0 winner of the reference shootout: Tyreus–Luyben on the relay test (SPEC §3.6).
#: ``tests/test_relay.py`` re-derives these from :func:`relay.relay_test`.
C0_GAINS = {"Kp": (38.33522, 37.94545), "Ti": (23.99536, 11.85290)}


@dataclass(frozen=True, kw_only=True)
class PISettings:
    """Settings of the PI backend.

    Attributes:
        Kp: proportional gains (top y_D→LT, bottom x_B→VB), (kmol/min) per mole fraction.
        Ti: integral times (min); Ki = Kp/Ti. ``inf`` disables the integral.
        Kd: derivative gains (kmol/min·min per mole fraction); zero in every paper config.
        max_rate: setpoint rate limit, mole fraction/min on both channels.
        filter_tau_min: first-order setpoint filter after the limiter (SIMC-2DoF); 0 = none.
        decoupler: static decoupler [[D11, D12], [D21, D22]] in deviation form around the
            nominal (L0, V0) (SPEC §3.1 step 6); ``None`` = identity.
        mv_bounds: MV clamp, kmol/min.
        bias: ``"start"`` seeds the integrals with the episode's starting MVs (bumpless at a
            pre-stage); ``"nominal"`` always seeds with (L0, V0) as the reference C0 does.
        detune: multiplies both Kp, leaving Ti unchanged.
    """

    Kp: tuple[float, float] = C0_GAINS["Kp"]
    Ti: tuple[float, float] = C0_GAINS["Ti"]
    Kd: tuple[float, float] = (0.0, 0.0)
    max_rate: float = 0.01
    filter_tau_min: float = 0.0
    decoupler: tuple[tuple[float, float], tuple[float, float]] | None = None
    mv_bounds: tuple[float, float] = (0.0, 10.0)
    bias: str = "start"
    detune: float = 1.0

    def __post_init__(self) -> None:
        if self.bias not in ("start", "nominal"):
            raise RegulatorySettingsError(
                f"PISettings.bias must be 'start' or 'nominal', got {self.bias!r}"
            )
        for name in ("max_rate", "detune"):  # NaN disabled the limiter / zeroed the MVs
            v = getattr(self, name)
            if not (is_finite_real(v) and v > 0):
                raise RegulatorySettingsError(f"PISettings.{name}={v!r}: a finite number > 0")
        if not (is_finite_real(self.filter_tau_min) and self.filter_tau_min >= 0):
            raise RegulatorySettingsError(
                f"PISettings.filter_tau_min={self.filter_tau_min!r}: >= 0 min"
            )
        for name in ("Kp", "Kd"):
            v = getattr(self, name)
            if len(v) != 2 or not all(is_finite_real(k) for k in v):
                raise RegulatorySettingsError(f"PISettings.{name}={v!r}: two finite gains")
        if len(self.Ti) != 2 or not all(_positive_time(t) for t in self.Ti):
            # inf: no integral action; 0 divided by zero, a negative one integrated backwards
            raise RegulatorySettingsError(
                f"PISettings.Ti={self.Ti!r}: two times > 0 min (inf: no integral)"
            )
        lo, hi = self.mv_bounds
        if not (is_finite_real(lo) and is_finite_real(hi) and lo < hi):
            raise RegulatorySettingsError(
                f"PISettings.mv_bounds={self.mv_bounds!r}: finite low < high"
            )
        if self.decoupler is not None and not np.all(np.isfinite(self.decoupler)):
            raise RegulatorySettingsError(
                f"PISettings.decoupler={self.decoupler!r}: finite entries"
            )

    def loop_params(self, params: ColumnAParameters) -> LoopParams:
        Kp = tuple(self.detune * k for k in self.Kp)
        Ki = tuple(
            0.0 if not np.isfinite(ti) else kp / ti for kp, ti in zip(Kp, self.Ti, strict=True)
        )
        dec = (
            (1.0, 0.0, 0.0, 1.0)
            if self.decoupler is None
            else (
                self.decoupler[0][0],
                self.decoupler[0][1],
                self.decoupler[1][0],
                self.decoupler[1][1],
            )
        )
        return LoopParams(
            Kp=Kp,
            Ki=Ki,
            Kd=self.Kd,
            max_rate=self.max_rate,
            filter_tau_min=self.filter_tau_min,
            mv_bounds=self.mv_bounds,
            decoupler=dec,
            decoupler_bias=(params.L0, params.V0),
        )


class PIBackend:
    """Decentralized PI on the LV plant for N ≥ 1 columns (rows), advanced in compiled
    blocks of ticks; row i's controller state is ``z[i]``."""

    name = "pid"

    def __init__(
        self,
        model: ColumnAModel,
        *,
        settings: PISettings | None = None,
        tick: TickSettings | None = None,
        n_rows: int = 1,
    ) -> None:
        self.model = model
        self.settings = settings or PISettings()
        self.tick = tick or TickSettings()
        self._loops = self.settings.loop_params(model.params)
        self._p0 = loop_vector(
            req=(0, 0), feed=(0, 0, 0), loops=self._loops, dt_min=self.tick.dt_min
        )
        self.z = np.zeros((n_rows, N_CONTROLLER))

    def reset_row(
        self,
        i: int,
        *,
        x0: np.ndarray,
        mv0: tuple[float, float],
        setpoint: tuple[float, float],
        feed: tuple[float, float, float],
    ) -> None:
        p = self.model.params
        bias = mv0 if self.settings.bias == "start" else (p.L0, p.V0)
        e0 = (setpoint[0] - x0[IDX_YD], x0[IDX_XB] - setpoint[1])
        self.z[i] = ControllerState(
            v=tuple(bias), e_prev=e0, limiter=tuple(setpoint), filtered=tuple(setpoint)
        ).as_array()

    def step(
        self,
        rows: np.ndarray,
        X: np.ndarray,
        *,
        requested: np.ndarray,
        feeds: np.ndarray,
        n_ticks: int,
        plant: list[np.ndarray | None] | None = None,
    ) -> BlockResult:
        """``n_ticks`` ticks of ``rows`` from the plant states ``X`` (R, 82) with the
        ``requested`` setpoints (R, 2) and ``feeds`` (R, 3); ``plant[r]`` switches row r to
        the general tick (``G_FIELDS``). Rows that complete keep their new controller state."""
        P = loop_rows(self._p0, requested, feeds)
        out = run_ticks(self.model, self.tick, X, self.z[rows], P, n_ticks, plant=plant)
        ok = [e is None for e in out.errors]
        if all(ok):
            self.z[rows] = out.z
        else:
            done = np.array(ok)
            self.z[rows[done]] = out.z[done]
        return out

    @property
    def loops(self) -> LoopParams:
        """The loop parameters of the tick (gains, limiter, decoupler, bounds)."""
        return self._loops

    def get_row(self, i: int) -> tuple:
        return (self.z[i].copy(),)

    def set_row(self, i: int, state: tuple) -> None:
        if len(state) != 1:  # an MPC's (z, mv, memory, controller) loaded as PI integrators
            raise RegulatoryBackendError(
                "set_state: the state is another backend's (an MPC's); this env runs PI"
            )
        self.z[i] = np.asarray(state[0], dtype=float)


def _positive_time(t) -> bool:
    """A reset time > 0 min, +inf included (no integral action); not NaN, not a bool."""
    return (is_finite_real(t) or t == float("inf")) and t > 0
