"""Column A parameters (Skogestad & Morari 1988; Skogestad 1997).

Units: kmol, min, mole fraction.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["NOMINAL_INPUTS", "N_STAGES", "N_STATES", "ColumnAParameters", "LevelLoops"]

N_STAGES = 41
N_STATES = 2 * N_STAGES


@dataclass(frozen=True, kw_only=True)
class ColumnAParameters:
    """Physical constants of Column A.

    Attributes:
        n_stages: total stages including reboiler (index 0) and total condenser (index 40).
        feed_stage: 1-indexed feed stage (21, i.e. array index 20).
        alpha: constant relative volatility.
        M0: nominal liquid holdup of every stage, kmol.
        tau_L: linear tray-hydraulic time constant, min.
        lam: K2 effect (vapour -> liquid flow coupling), off by default.
        F0, qF0: nominal feed rate (kmol/min) and liquid fraction used by the hydraulics.
        L0, V0: nominal reflux and boilup, kmol/min.
    """

    n_stages: int = N_STAGES
    feed_stage: int = 21
    alpha: float = 1.5
    M0: float = 0.5
    tau_L: float = 0.063
    lam: float = 0.0
    F0: float = 1.0
    qF0: float = 1.0
    L0: float = 2.70629
    V0: float = 3.20629

    @property
    def L0b(self) -> float:
        """Nominal liquid flow below the feed, kmol/min."""
        return self.L0 + self.qF0 * self.F0

    @property
    def V0t(self) -> float:
        """Nominal vapour flow above the feed, kmol/min."""
        return self.V0 + (1.0 - self.qF0) * self.F0

    @property
    def feed_index(self) -> int:
        return self.feed_stage - 1


@dataclass(frozen=True, kw_only=True)
class LevelLoops:
    """P-only LV level loops: D = D_bias + Kc_D (M_D - M_D_sp), B likewise on M_B (kmol/min)."""

    Kc_D: float = 10.0
    Kc_B: float = 10.0
    M_D_sp: float = 0.5
    M_B_sp: float = 0.5
    D_bias: float = 0.5
    B_bias: float = 0.5


#: Nominal inputs (kmol/min, mole fraction, -).
NOMINAL_INPUTS = {"LT": 2.70629, "VB": 3.20629, "D": 0.5, "B": 0.5, "F": 1.0, "zF": 0.5, "qF": 1.0}
