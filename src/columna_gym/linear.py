"""Linearization of the LV-closed plant and the numbers control engineers read off it."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .model import IDX_XB, IDX_YD, ColumnAModel

__all__ = ["Linearization", "linearize"]


@dataclass(frozen=True, kw_only=True, eq=False)
class Linearization:
    """ẋ = A dx + B du + Bd dd, dy = C dx around (x_ss, u_ss, d_ss), LV level loops inside A.

    Units: time in min; du = (dLT, dVB) kmol/min; dd = (dF kmol/min, dzF mole fraction);
    dy = (dy_D, dx_B) mole fraction.
    """

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    x_ss: np.ndarray
    u_ss: np.ndarray
    d_ss: np.ndarray
    qF: float = 1.0

    @cached_property
    def G0(self) -> np.ndarray:
        """Steady-state gain −C A⁻¹ [B Bd], shape (2, 4): columns LT, VB, F, zF."""
        return -self.C @ np.linalg.solve(self.A, np.hstack([self.B, self.Bd]))

    @property
    def G_mv(self) -> np.ndarray:
        """G^LV(0) against (LT, VB)."""
        return self.G0[:, :2]

    @property
    def G_d(self) -> np.ndarray:
        """Disturbance gains against (F, zF)."""
        return self.G0[:, 2:]

    @property
    def rga(self) -> np.ndarray:
        """Relative gain array G ∘ (G⁻¹)ᵀ of G_mv."""
        G = self.G_mv
        return G * np.linalg.inv(G).T

    @property
    def cond(self) -> float:
        """2-norm condition number of G_mv."""
        return float(np.linalg.cond(self.G_mv))

    def drift_from(self, nominal: Linearization | np.ndarray, *, ord: int | str = 2) -> float:
        """‖A − A_nom‖ / ‖A_nom‖: how far this linearization's dynamics are from the
        nominal one's (``nominal`` a Linearization or its A); ``ord`` the matrix norm
        (numpy's: 2 the spectral norm, the operating points' ``drift_rel``; ``"fro"``)."""
        A_nom = nominal.A if isinstance(nominal, Linearization) else np.asarray(nominal)
        return float(np.linalg.norm(self.A - A_nom, ord) / np.linalg.norm(A_nom, ord))

    @cached_property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A (1/min), slowest first."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.argsort(np.abs(ev.real))]

    @property
    def time_constants(self) -> np.ndarray:
        """1/|Re λ| in min over the stable eigenvalues, slowest first."""
        ev = self.eigenvalues
        ev = ev[ev.real < 0]
        return 1.0 / np.abs(ev.real)


def linearize(model: ColumnAModel, x_ss: np.ndarray, P: np.ndarray) -> Linearization:
    """Exact Jacobians of the LV-closed model at ``x_ss`` and inputs P = (LT, VB, F, zF, qF)."""
    P = np.asarray(P, dtype=float)
    A, Bp = (np.asarray(m) for m in model.jac_lv(x_ss, P))
    C = np.zeros((2, model.n_states))
    C[0, IDX_YD] = 1.0
    C[1, IDX_XB] = 1.0
    return Linearization(
        A=A,
        B=Bp[:, 0:2].copy(),
        Bd=Bp[:, 2:4].copy(),
        C=C,
        x_ss=np.array(x_ss, float),
        u_ss=P[0:2].copy(),
        d_ss=P[2:4].copy(),
        qF=float(P[4]),
    )
