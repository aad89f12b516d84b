"""Steady states of the LV-closed column: damped Newton on the exact Jacobian, with a long
integration as the fall-back warm start, and the on-spec pre-stage solve (SPEC §2.2, §2.5)."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import PreStageInfeasibleError, SteadyStateError
from .model import IDX_XB, IDX_YD, ColumnAModel
from .simulator import Simulator
from .spec import SPEC
from .validation import state_problem

__all__ = ["PreStage", "SteadyStateSettings", "solve_lv_steady_state", "solve_pre_stage"]


@dataclass(frozen=True, kw_only=True)
class SteadyStateSettings:
    """Settings of the steady-state solvers.

    Attributes:
        tol: accept when ‖f‖∞ ≤ tol (mole fraction/min and kmol/min).
        max_newton: Newton iterations per attempt.
        settle_min: length of the LV-closed integration used as a warm start when Newton
            fails from the given guess (Skogestad's ``cola_init`` used 20 000 min).
    """

    tol: float = 1e-10
    max_newton: int = 60
    settle_min: float = 20_000.0


@dataclass(frozen=True, kw_only=True)
class PreStage:
    """An on-spec steady state: MVs (LT*, VB*) in kmol/min and the state they hold."""

    F: float
    zF: float
    qF: float
    LT: float
    VB: float
    state: np.ndarray
    y_D: float
    x_B: float
    composition_error: float
    residual: float


def _unphysical(model: ColumnAModel, x: np.ndarray) -> str | None:
    """Why a converged steady state is no plant's (a holdup or composition out of range, a
    negative product flow: the level loops would need a valve to pump backwards), or None."""
    why = state_problem(x)
    if why is not None:
        return why
    D, B = (float(v) for v in model.level_flows(x))
    if D < 0 or B < 0:
        return f"a negative product flow (D = {D:.3g}, B = {B:.3g} kmol/min)"
    return None


def _damped_newton(fun, jac, z, *, tol, max_iter, physical):
    """Newton with backtracking on ‖f‖∞; returns (z, ‖f‖∞). Stops when no step helps."""
    r = fun(z)
    nr = np.abs(r).max()
    for _ in range(max_iter):
        if nr <= tol * 1e-3:
            break
        try:
            step = np.linalg.solve(jac(z), -r)
        except np.linalg.LinAlgError:
            break
        alpha, improved = 1.0, False
        while alpha > 1e-6:
            zt = z + alpha * step
            if physical(zt):
                rt = fun(zt)
                nt = np.abs(rt).max()
                if nt < (1 - 1e-4 * alpha) * nr:
                    z, r, nr, improved = zt, rt, nt, True
                    break
            alpha *= 0.5
        if not improved:
            break
    return z, nr


def solve_lv_steady_state(
    model: ColumnAModel,
    simulator: Simulator,
    P: np.ndarray,
    x_guess: np.ndarray,
    *,
    settings: SteadyStateSettings,
) -> tuple[np.ndarray, float]:
    """LV-closed steady state at inputs ``P = (LT, VB, F, zF, qF)``; returns (X, ‖f‖∞)."""
    P = np.asarray(P, dtype=float)
    f = model.f_lv
    jac = model.jac_lv

    def fun(x):
        return np.asarray(f(x, P)).ravel()

    def J(x):
        return np.asarray(jac(x, P)[0])

    x, res = _damped_newton(
        fun,
        J,
        np.asarray(x_guess, float),
        tol=settings.tol,
        max_iter=settings.max_newton,
        physical=lambda z: state_problem(z) is None,
    )
    where = f"LT={P[0]:g}, VB={P[1]:g}, F={P[2]:g}, zF={P[3]:g}, qF={P[4]:g}"
    if res <= settings.tol:
        return _checked_state(model, x, res, where)
    # Newton could not get there from the guess: let the plant itself settle, then polish.
    settled = simulator.integrate(
        np.asarray(x_guess, float), np.array([0.0, settings.settle_min]), P[None, :]
    )[-1]
    x, res = _damped_newton(
        fun,
        J,
        settled,
        tol=settings.tol,
        max_iter=settings.max_newton,
        physical=lambda z: state_problem(z) is None,
    )
    if res > settings.tol:
        raise SteadyStateError(f"LV-closed steady state not found at {where}", residual=res)
    return _checked_state(model, x, res, where)


def _checked_state(model: ColumnAModel, x: np.ndarray, res: float, where: str):
    why = _unphysical(model, x)
    if why is not None:
        raise SteadyStateError(f"the LV-closed steady state at {where} has {why}", residual=res)
    return x, res


def _augmented(model: ColumnAModel, target: tuple[float, float]):
    """Residual and Jacobian of (f_lv(X, LT, VB) = 0, y_D = y*, x_B = x*) in z = (X, LT, VB)."""
    X = model.X
    mv = ca.SX.sym("mv", 2)
    d = ca.SX.sym("d", 3)  # F, zF, qF
    ode = ca.substitute(model.ode_lv, model.P, ca.vertcat(mv, d))
    res = ca.vertcat(ode, X[IDX_YD] - target[0], X[IDX_XB] - target[1])
    z = ca.vertcat(X, mv)
    return ca.Function("pre_stage", [z, d], [res, ca.jacobian(res, z)])


def solve_pre_stage(
    model: ColumnAModel,
    simulator: Simulator,
    *,
    F: float,
    zF: float,
    qF: float,
    x_guess: np.ndarray,
    mv_guess: tuple[float, float],
    target: tuple[float, float] = SPEC,
    mv_bounds: tuple[float, float] = (0.0, 10.0),
    composition_tol: float = 5e-4,
    settings: SteadyStateSettings,
) -> PreStage:
    """(LT*, VB*) whose LV-closed steady state meets ``target`` (y_D, x_B).

    Solves the 84 equations of the square augmented system with Newton on the exact Jacobian.
    Raises :class:`PreStageInfeasibleError` when no solution lies inside ``mv_bounds``.
    """
    fj = _augmented(model, target)
    d = np.array([F, zF, qF], float)
    lo, hi = mv_bounds

    def fun(z):
        return np.asarray(fj(z, d)[0]).ravel()

    def jac(z):
        return np.asarray(fj(z, d)[1])

    def physical(z):
        return state_problem(z[:-2]) is None and lo <= z[-2] <= hi and lo <= z[-1] <= hi

    z0 = np.r_[np.asarray(x_guess, float), mv_guess]
    z, res = _damped_newton(
        fun, jac, z0, tol=settings.tol, max_iter=settings.max_newton, physical=physical
    )
    x, LT, VB = z[:-2], float(z[-2]), float(z[-1])
    err = max(abs(x[IDX_YD] - target[0]), abs(x[IDX_XB] - target[1]))
    why = _unphysical(model, x)
    if res > settings.tol or err > composition_tol or why is not None:
        raise PreStageInfeasibleError(
            f"no on-spec pre-stage found at F={F:g}, zF={zF:g} inside LT, VB in [{lo:g}, {hi:g}]"
            f" (best ‖f‖∞ = {res:.2g}, composition error {err:.2g} at LT={LT:.5g}, VB={VB:.5g}"
            + (f"; it has {why})" if why else ")")
        )
    f_res = float(np.abs(np.asarray(model.f_lv(x, [LT, VB, F, zF, qF]))).max())
    return PreStage(
        F=F,
        zF=zF,
        qF=qF,
        LT=LT,
        VB=VB,
        state=x,
        y_D=float(x[IDX_YD]),
        x_B=float(x[IDX_XB]),
        composition_error=float(err),
        residual=f_res,
    )
