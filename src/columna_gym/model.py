"""The Column A equations, written once in CasADi SX.

Every consumer (simulator, steady-state solver, linearizer, MPC, gate) takes a
:class:`ColumnAModel` and uses its symbolic right-hand side, so the Jacobians are exact and
there is a single source of the physics (SPEC §1.3, §1.4).

State ``X`` (82): ``X[0:41]`` light-component liquid mole fractions, reboiler -> condenser;
``X[41:82]`` liquid holdups in kmol, same order. ``x_B = X[0]``, ``y_D = X[40]``.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cached_property

import casadi as ca

from .params import ColumnAParameters, LevelLoops

__all__ = [
    "IDX_MB",
    "IDX_MD",
    "IDX_XB",
    "IDX_YD",
    "LV_INPUTS",
    "OPEN_INPUTS",
    "SYMBOLIC_PARAMS",
    "ColumnAModel",
]

#: Inputs of the open-loop model (kmol/min except zF mole fraction and qF dimensionless).
OPEN_INPUTS = ("LT", "VB", "D", "B", "F", "zF", "qF")
#: Inputs of the LV-closed model: D and B come from the level loops.
LV_INPUTS = ("LT", "VB", "F", "zF", "qF")

IDX_XB, IDX_YD, IDX_MB, IDX_MD = 0, 40, 41, 81
#: Physical constants the parametric plant takes as inputs (plant-model mismatch): relative
#: volatility, liquid hydraulic time constant (min), nominal tray holdup (kmol).
SYMBOLIC_PARAMS = ("alpha", "tau_L", "M0")


def _vapour_flows(par: ColumnAParameters, VB, F, qF) -> list:
    """2. Vapour leaving stage i (0..39); the feed's vapour fraction joins above the feed."""
    return [VB if i < par.feed_index else VB + (1 - qF) * F for i in range(par.n_stages - 1)]


def _tray_liquid_flows(par: ColumnAParameters, M, V) -> list:
    """3. Liquid leaving trays 1..39: linearized hydraulics around the *nominal* flows."""
    out = []
    for i in range(1, par.n_stages - 1):
        if i <= par.feed_index:
            out.append(par.L0b + (M[i] - par.M0) / par.tau_L + par.lam * (V[i - 1] - par.V0))
        else:
            out.append(par.L0 + (M[i] - par.M0) / par.tau_L + par.lam * (V[i - 1] - par.V0t))
    return out


def _stage_balances(par: ColumnAParameters, X, LT, VB, D, B, F, zF, qF):
    """dX/dt for the 41-stage column; SPEC §1.3 step by step. Works on SX or numbers."""
    n, nf = par.n_stages, par.feed_index
    x = [X[i] for i in range(n)]
    M = [X[n + i] for i in range(n)]
    # 1. VLE on the equilibrium stages (the condenser is not one).
    y = [par.alpha * x[i] / (1 + (par.alpha - 1) * x[i]) for i in range(n - 1)]
    V = _vapour_flows(par, VB, F, qF)
    L = [None, *_tray_liquid_flows(par, M, V), LT]
    dM = [None] * n
    dMx = [None] * n
    for i in range(1, n - 1):
        dM[i] = L[i + 1] - L[i] + V[i - 1] - V[i]
        dMx[i] = L[i + 1] * x[i + 1] - L[i] * x[i] + V[i - 1] * y[i - 1] - V[i] * y[i]
    dM[nf] = dM[nf] + F
    dMx[nf] = dMx[nf] + F * zF
    # Reboiler and total condenser.
    dM[0] = L[1] - V[0] - B
    dMx[0] = L[1] * x[1] - V[0] * y[0] - B * x[0]
    dM[n - 1] = V[n - 2] - LT - D
    dMx[n - 1] = V[n - 2] * y[n - 2] - (LT + D) * x[n - 1]
    dx = [(dMx[i] - x[i] * dM[i]) / M[i] for i in range(n)]
    return dx + dM


def _summary(par: ColumnAParameters, X, U):
    """(y_D, x_B, M_D, M_B, min x, max x, min tray liquid flow, min holdup) of (X, U)."""
    n = par.n_stages
    M = [X[n + i] for i in range(n)]
    V = _vapour_flows(par, U[1], U[4], U[6])
    L = ca.vertcat(*_tray_liquid_flows(par, M, V))
    return ca.vertcat(
        X[IDX_YD],
        X[IDX_XB],
        X[IDX_MD],
        X[IDX_MB],
        ca.mmin(X[:n]),
        ca.mmax(X[:n]),
        ca.mmin(L),
        ca.mmin(X[n:]),
    )


class ColumnAModel:
    """Symbolic Column A with its LV level loops.

    Attributes (CasADi):
        X: SX state (82).
        U: SX open-loop inputs ``OPEN_INPUTS`` (7).
        P: SX LV-closed inputs ``LV_INPUTS`` (5).
        f_open: Function (X, U) -> dX/dt.
        f_lv: Function (X, P) -> dX/dt with D, B from the P level loops (continuous law).
        jac_lv: Function (X, P) -> (df/dX, df/dP) exact.
        level_flows: Function (X) -> (D, B) of the level loops.
    """

    def __init__(
        self, *, params: ColumnAParameters | None = None, level: LevelLoops | None = None
    ) -> None:
        self.params = params or ColumnAParameters()
        self.level = level or LevelLoops()
        n = self.params.n_stages
        self.n_states = 2 * n
        self.X = ca.SX.sym("X", self.n_states)
        self.U = ca.SX.sym("U", len(OPEN_INPUTS))
        self.P = ca.SX.sym("P", len(LV_INPUTS))
        self.ode_open = ca.vertcat(*_stage_balances(self.params, self.X, *ca.vertsplit(self.U)))
        D, B = self.level_law(self.X)
        LT, VB, F, zF, qF = ca.vertsplit(self.P)
        self.ode_lv = ca.vertcat(*_stage_balances(self.params, self.X, LT, VB, D, B, F, zF, qF))

    def level_law(self, X):
        """(D, B) in kmol/min from the P level loops on M_D = X[81] and M_B = X[41]."""
        lv = self.level
        D = lv.D_bias + lv.Kc_D * (X[IDX_MD] - lv.M_D_sp)
        B = lv.B_bias + lv.Kc_B * (X[IDX_MB] - lv.M_B_sp)
        return D, B

    @cached_property
    def f_open(self) -> ca.Function:
        return ca.Function("f_open", [self.X, self.U], [self.ode_open], ["X", "U"], ["dX"])

    @cached_property
    def f_lv(self) -> ca.Function:
        return ca.Function("f_lv", [self.X, self.P], [self.ode_lv], ["X", "P"], ["dX"])

    @cached_property
    def jac_lv(self) -> ca.Function:
        A = ca.jacobian(self.ode_lv, self.X)
        Bp = ca.jacobian(self.ode_lv, self.P)
        return ca.Function("jac_lv", [self.X, self.P], [A, Bp], ["X", "P"], ["A", "B"])

    @cached_property
    def state_summary(self) -> ca.Function:
        """(X, U) -> (y_D, x_B, M_D, M_B, min x, max x, min tray liquid flow, min holdup): the
        signals the constraints and trip checks read, from the same equations as the RHS."""
        out = _summary(self.params, self.X, self.U)
        return ca.Function("state_summary", [self.X, self.U], [out], ["X", "U"], ["summary"])

    @cached_property
    def parametric(self) -> tuple[ca.Function, ca.Function]:
        """The open-loop plant with ``SYMBOLIC_PARAMS`` as inputs: (f(X, U, theta) -> dX/dt,
        summary(X, U, theta)). The other constants are this model's. A separate function, so
        the constant-folded ``f_open`` the default path runs is unchanged."""
        theta = ca.SX.sym("theta", len(SYMBOLIC_PARAMS))
        par = replace(self.params, **dict(zip(SYMBOLIC_PARAMS, ca.vertsplit(theta), strict=True)))
        ode = ca.vertcat(*_stage_balances(par, self.X, *ca.vertsplit(self.U)))
        f = ca.Function("f_param", [self.X, self.U, theta], [ode], ["X", "U", "theta"], ["dX"])
        summary = _summary(par, self.X, self.U)
        summ = ca.Function("summary_param", [self.X, self.U, theta], [summary])
        return f, summ

    def tray_liquid_flows(self, M, VB, F, qF) -> list:
        """Liquid leaving trays 1..39 (kmol/min) for holdups ``M`` (41, kmol) and the vapour
        of VB, F, qF: the hydraulics of the right-hand side, on numbers or SX."""
        V = _vapour_flows(self.params, VB, F, qF)
        return _tray_liquid_flows(self.params, M, V)

    @cached_property
    def level_flows(self) -> ca.Function:
        D, B = self.level_law(self.X)
        return ca.Function("level_flows", [self.X], [D, B], ["X"], ["D", "B"])
