"""Composition analyzers: sampling, dead time and noise between the plant and the supervisor.

The paper measures y_D and x_B exactly and instantly; :class:`Measurement` (the env's
``measurement=``) makes the analyzers real: a sample every ``sample_min`` minutes reports the
true composition of ``dead_time_min`` earlier plus Gaussian noise of ``noise_std`` (drawn
from the env's seeded generator), and the supervisor sees the latest sample. IAE and the
constraint margins stay on the true plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError
from .tolerances import TIME_TOL_MIN, is_whole
from .validation import is_finite_real

__all__ = ["REGULATORY_VIEWS", "Analyzer", "Measurement"]

#: What the regulatory loops control on: the true compositions or the analyzers.
REGULATORY_VIEWS = ("true", "analyzer")


@dataclass(frozen=True, kw_only=True)
class Measurement:
    """The y_D / x_B analyzers.

    Attributes:
        noise_std: (σ_yD, σ_xB), mole fraction, per sample; ≥ 0.
        sample_min: analyzer cycle, min (> 0); ``None``: one sample at the end of every
            5-min step (the paper's instant measurement when there is no dead time).
        dead_time_min: transport and analysis delay, min (≥ 0; a multiple of the 0.05-min
            tick): a sample at t reports the true composition at t − dead time.
        regulatory: ``"true"``: the regulatory layer controls on the true compositions (the
            analyzers inform the supervisor only); ``"analyzer"``: the PI loops control on
            the latest analyzer sample, held between samples (``sample_min`` must divide the
            5-min step). The MPC backend controls on the full plant state, so it takes
            ``"true"`` only (an MPC on analyzers needs a state estimator, not built).
    """

    noise_std: tuple[float, float] = (0.0, 0.0)
    sample_min: float | None = None
    dead_time_min: float = 0.0
    regulatory: str = "true"

    def __post_init__(self) -> None:
        std = tuple(self.noise_std) if isinstance(self.noise_std, tuple | list | np.ndarray) else ()
        if len(std) != 2 or not all(is_finite_real(s) and s >= 0 for s in std):
            raise InvalidInputError(
                "noise_std",
                f"expected two finite stds >= 0 (mole fraction), got {self.noise_std!r}",
            )
        if self.sample_min is not None and not (
            is_finite_real(self.sample_min) and self.sample_min > 0
        ):
            raise InvalidInputError("sample_min", f"{self.sample_min!r} must be > 0 minutes")
        if not (is_finite_real(self.dead_time_min) and self.dead_time_min >= 0):
            raise InvalidInputError("dead_time_min", f"{self.dead_time_min!r} must be >= 0 minutes")
        if self.regulatory not in REGULATORY_VIEWS:
            raise InvalidInputError(
                "regulatory", f"{self.regulatory!r}; valid: {', '.join(REGULATORY_VIEWS)}"
            )

    @property
    def exact(self) -> bool:
        """The paper's measurement: exact, instant, every step."""
        return (
            tuple(self.noise_std) == (0.0, 0.0)
            and self.dead_time_min == 0
            and self.sample_min is None
            and self.regulatory == "true"
        )


class Analyzer:
    """The analyzers' running state for one env: the true history they sample from and the
    latest sample (a value: ``state()`` / ``set_state()`` for forks)."""

    def __init__(self, m: Measurement, *, dt_min: float, step_min: float) -> None:
        self.m = m
        self.dt = dt_min
        self.period = m.sample_min if m.sample_min is not None else step_min
        k = m.dead_time_min / dt_min
        if not is_whole(k):
            raise InvalidInputError(
                "dead_time_min", f"{m.dead_time_min!r} must be a multiple of the {dt_min} min tick"
            )
        self.lag = round(k)  # ticks

    def reset(self, y0: float, x0: float, rng: np.random.Generator) -> tuple[float, float]:
        """At t = 0 the analyzers sample the start (the plant sat there before)."""
        self._y0, self._x0 = float(y0), float(x0)
        self._t = np.zeros(0)
        self._y = np.zeros(0)
        self._x = np.zeros(0)
        self._last_sample = 0.0
        self.latest = self._noisy(self._y0, self._x0, rng)
        return self.latest

    def advance(
        self, t_ticks: np.ndarray, y: np.ndarray, x: np.ndarray, rng: np.random.Generator
    ) -> tuple[float, float]:
        """Take in a step's tick rows (times from the episode start, min) and return the
        latest sample at its end."""
        self._t = np.concatenate([self._t, t_ticks])
        self._y = np.concatenate([self._y, y])
        self._x = np.concatenate([self._x, x])
        t_end = float(t_ticks[-1])
        n = math.floor((t_end + TIME_TOL_MIN) / self.period)
        k = round(self._last_sample / self.period) + 1
        for j in range(k, n + 1):
            self.latest = self._sample(j * self.period, rng)
            self._last_sample = j * self.period
        keep = self._t >= t_end - self.m.dead_time_min - self.period - TIME_TOL_MIN
        self._t, self._y, self._x = self._t[keep], self._y[keep], self._x[keep]
        return self.latest

    def _sample(self, t_s: float, rng) -> tuple[float, float]:
        src = t_s - self.m.dead_time_min
        if src <= TIME_TOL_MIN:
            return self._noisy(self._y0, self._x0, rng)
        i = int(np.argmin(np.abs(self._t - src)))  # the tick at that time (exact multiple)
        return self._noisy(float(self._y[i]), float(self._x[i]), rng)

    def _noisy(self, y: float, x: float, rng) -> tuple[float, float]:
        sy, sx = self.m.noise_std
        if sy > 0:
            y += float(rng.normal(0.0, sy))
        if sx > 0:
            x += float(rng.normal(0.0, sx))
        return (y, x)

    def state(self) -> tuple:
        return (
            self._y0,
            self._x0,
            self._t.copy(),
            self._y.copy(),
            self._x.copy(),
            self._last_sample,
            self.latest,
        )

    def set_state(self, s: tuple) -> None:
        self._y0, self._x0 = s[0], s[1]
        self._t, self._y, self._x = s[2].copy(), s[3].copy(), s[4].copy()
        self._last_sample, self.latest = s[5], s[6]
