"""A regime-aware hybrid: the fixed spec over the MPC for local regulation, an expert
supervisor (the LLM) only when re-planning is warranted.

Every cycle a :class:`RegimeDetector` looks at what the supervisor can know (the
observation: compositions, applied MVs, feed) and fires on one of three reasons:

* ``drift``: the MPC's nominal linearization no longer describes the plant. The measure is
  ‖A(x̄) − A_nom‖_F / ‖A_nom‖_F, with x̄ the steady state the column settles to at the
  current feed and applied MVs (so it reads the operating regime, not a transient), and
  the gain matrix's condition number cond(G_mv) there;
* ``off_spec_start``: the episode starts far from the operator spec;
* ``persistent_offset``: the compositions stay away from the target for several cycles.

The expert then proposes until the plant is back in the MPC's region (offset small for
``handback_cycles`` cycles and no drift). The gate belongs to the env (the hybrid's configs run
behind it), so every proposal of the expert is judged. Default thresholds come from the 12
off-grid training points only: :data:`DEFAULT_THRESHOLDS_SOURCE`, ``docs/hybrid.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from columna_gym.env import OBS_INDEX
from columna_gym.spec import SPEC
from columna_gym.validation import is_count, is_finite_real

__all__ = [
    "CALIBRATION",
    "DEFAULT_THRESHOLDS_SOURCE",
    "HybridSupervisor",
    "RegimeDetector",
    "RegimeSettings",
    "regime_measures",
]

#: the calibration written by ``scripts/hybrid_thresholds.py`` (see DEFAULT_THRESHOLDS_SOURCE)
CALIBRATION = json.loads(
    (Path(__file__).resolve().parent / "data" / "hybrid_thresholds.json").read_text()
)
DEFAULT_THRESHOLDS_SOURCE = (
    "drift, cond(G_mv) and the offset band = 1.25 x their largest values along the "
    "disturbance-rejection episodes of training_ops(12, seed=0) with the spec held over the "
    "MPC (where the MPC is the reference, the detector stays quiet); the start offset 0.02 "
    "is exceeded by 10 of those points' 12 natural (off-spec) starts"
)


@dataclass(frozen=True, kw_only=True)
class RegimeSettings:
    """When the hybrid hands over to the expert and back.

    Attributes:
        drift_threshold: relative Frobenius distance of A from the nominal A above which the
            regime is the expert's.
        cond_threshold: cond(G_mv) above which the regime is the expert's (ill-conditioned
            gains: the MPC's moves lose precision).
        start_offset: |y_D − y*| + |x_B − x*| at reset above which the start is off spec,
            mole fraction.
        offset_band, offset_cycles: a persistent offset is |y_D − y*| + |x_B − x*| above
            the band for this many consecutive cycles.
        handback_band, handback_cycles: hand back after this many consecutive cycles inside
            the band with no drift.
    """

    drift_threshold: float = CALIBRATION["drift_threshold"]
    cond_threshold: float = CALIBRATION["cond_threshold"]
    start_offset: float = 0.02
    offset_band: float = CALIBRATION["offset_band"]
    offset_cycles: int = 3
    handback_band: float = 2e-3
    handback_cycles: int = 2

    def __post_init__(self) -> None:
        bands = ("drift_threshold", "cond_threshold", "start_offset", "offset_band")
        for name in (*bands, "handback_band"):
            v = getattr(self, name)
            if not (is_finite_real(v) and v >= 0):  # NaN switched the detector off
                raise ValueError(f"RegimeSettings.{name}={v!r}: a finite number >= 0")
        for name in ("offset_cycles", "handback_cycles"):
            v = getattr(self, name)
            if not (is_count(v) and v >= 1):
                raise ValueError(f"RegimeSettings.{name}={v!r}: a whole number >= 1")


@lru_cache(maxsize=4096)
def _measures_cached(F: float, zF: float, LT: float, VB: float) -> tuple[float, float]:
    col, lin_nom = _nominal()
    try:
        xs = col.steady_state(F=F, zF=zF, LT=LT, VB=VB)
    except Exception:  # no steady state at these MVs (a drained holdup): out of region
        return float("inf"), float("inf")
    lin = col.linearize(xs, LT=LT, VB=VB, F=F, zF=zF)
    drift = lin.drift_from(lin_nom, ord="fro")  # the detector's calibrated measure
    return drift, float(lin.cond)


@lru_cache(maxsize=1)
def _nominal():
    """The column and its linearization at the nominal point."""
    from columna_gym import ColumnA

    col = ColumnA()
    return col, col.linearize(col.nominal_state(), LT=col.params.L0, VB=col.params.V0)


def regime_measures(*, F: float, zF: float, LT: float, VB: float) -> tuple[float, float]:
    """(drift, cond(G_mv)) at the steady state of feed (F, zF) under MVs (LT, VB); rounded
    inputs share one solve (a cycle repeats the same MVs while they hold)."""
    return _measures_cached(round(F, 6), round(zF, 6), round(LT, 5), round(VB, 5))


class RegimeDetector:
    """Decides, cycle by cycle, whose regime it is (see the module docstring)."""

    def __init__(self, settings: RegimeSettings | None = None) -> None:
        self.settings = settings or RegimeSettings()
        self.reset(None)

    def reset(self, info: dict | None) -> None:
        self._offset_run = 0
        self._inside_run = 0

    def handed_over(self) -> None:
        """Start counting afresh: the cycles back in region, and (for the hand-back after
        them) the cycles off the band, which :meth:`fires` does not see while the expert
        proposes."""
        self._inside_run = 0
        self._offset_run = 0

    def fires(self, obs: np.ndarray, info: dict, *, cycle: int) -> str | None:
        """The reason to hand over now, or None."""
        s = self.settings
        e = target_offset(obs, info)
        self._offset_run = self._offset_run + 1 if e > s.offset_band else 0
        if cycle == 0 and e > s.start_offset:
            return "off_spec_start"
        drift, cond = obs_measures(obs)
        if drift > s.drift_threshold:
            return f"drift {drift:.3f} > {s.drift_threshold:g}"
        if cond > s.cond_threshold:
            return f"cond(G_mv) {cond:.3g} > {s.cond_threshold:g}"
        if self._offset_run >= s.offset_cycles:
            return f"persistent_offset {e:.2e} for {self._offset_run} cycles"
        return None

    def back_in_region(self, obs: np.ndarray, info: dict) -> bool:
        s = self.settings
        e = target_offset(obs, info)
        drift, cond = obs_measures(obs)
        ok = e < s.handback_band and drift <= s.drift_threshold and cond <= s.cond_threshold
        self._inside_run = self._inside_run + 1 if ok else 0
        return self._inside_run >= s.handback_cycles


def obs_measures(obs: np.ndarray) -> tuple[float, float]:
    """:func:`regime_measures` at an observation's feed and MVs."""
    return regime_measures(**{k: obs[OBS_INDEX[k]] for k in ("F", "zF", "LT", "VB")})


def target_offset(obs: np.ndarray, info: dict) -> float:
    """|y_D − y*| + |x_B − x*| against the operator target of the coming step (the
    detector's offset, mole fraction)."""
    tgt = info.get("next_target") or info.get("target") or SPEC
    y, x = obs[OBS_INDEX["y_D"]], obs[OBS_INDEX["x_B"]]
    return abs(float(y) - tgt[0]) + abs(float(x) - tgt[1])


class HybridSupervisor:
    """The fixed spec while the MPC's region holds, ``expert`` while it does not.

    Args:
        expert: any ``Supervisor`` (the LLM supervisor in configs ``C4``/``C4_v2``).
        settings: the detector's thresholds (:class:`RegimeSettings`).
        local: the supervisor of the MPC's region (default: the fixed spec).

    ``switches`` lists every hand-over and hand-back of the episode as
    ``{"cycle", "t_min", "to", "reason"}``; ``expert_cycles`` counts the expert's proposals.
    """

    def __init__(self, *, expert, settings: RegimeSettings | None = None, local=None) -> None:
        from .fixed import FixedSpec

        self.expert = expert
        self.local = local or FixedSpec()
        self.detector = RegimeDetector(settings)
        self.name = f"hybrid({getattr(expert, 'name', type(expert).__name__)})"
        self.reset()

    @property
    def log(self):
        """The expert's per-cycle log (the LLM's records), what a sweep record keeps."""
        return getattr(self.expert, "log", [])

    @property
    def client(self):
        return getattr(self.expert, "client", None)

    @property
    def prompt(self):
        return getattr(self.expert, "prompt", None)

    def reset(self, *, seed: int | None = None, info: dict | None = None) -> None:
        self.local.reset(seed=seed, info=info)
        self.expert.reset(seed=seed, info=info)
        self.detector.reset(info)
        self.switches: list[dict] = []
        self.expert_cycles = 0
        self._cycle = 0
        self._expert_on = False

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        if self._expert_on:
            reason = "back_in_region" if self.detector.back_in_region(obs, info) else None
        else:
            reason = self.detector.fires(obs, info, cycle=self._cycle)
            if reason is not None:
                self.detector.handed_over()
        if reason is not None:
            self._expert_on = not self._expert_on
            to = "expert" if self._expert_on else "local"
            t = float(info.get("t_min", 0.0))
            self.switches.append({"cycle": self._cycle, "t_min": t, "to": to, "reason": reason})
        self._cycle += 1
        if self._expert_on:
            self.expert_cycles += 1
            return self.expert.act(obs, info)
        return self.local.act(obs, info)
