"""Linear MPC on the LV-closed linearization (C1 and the agent backend; SPEC §4).

The plant model is the twin's exact linearization (level loops inside A), discretized once
per linearization point, condensed into a box-constrained QP over the 2·N MV deviations and
solved through ``qpsolvers`` (OSQP by default, at tight tolerances). Cost, as in the paper:

    q Σ_{k=1..N} ‖y_k − y_sp‖² + r Σ_{k=0..N−1} ‖u_k − u_{k−1}‖²,

with u_{−1} the move applied at the previous solve of the same controller: 0 (the bias) for a
fresh controller. Full-state feedback; the current F and zF enter as constant measured
disturbances over the horizon (no forecast); no offset-free term unless ``offset_free``.

Discretization ``"collocation"`` is what do-mpc does by default (orthogonal collocation,
Radau, degree 2, one element per step), which for a linear model is one step of the 2-stage
Radau IIA method: x⁺ = R(hA)x + (R(hA) − I)A⁻¹(Bu + B_d d), R(Z) = (I − 2Z/3 + Z²/6)⁻¹(I + Z/3).
``"zoh"`` is the exact matrix-exponential hold.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from ..linear import Linearization, linearize
from ..model import ColumnAModel
from ..tolerances import is_whole
from ..validation import is_count, is_finite_real
from .base import RegulatoryBackendError, RegulatorySettingsError
from .batch_block import BlockResult, run_ticks
from .closed_loop import (
    N_CONTROLLER,
    TRAJ_FIELDS,
    ControllerState,
    LoopParams,
    TickSettings,
    loop_rows,
    loop_vector,
)

__all__ = [
    "EXACT_SOLVERS",
    "MPC_PRESETS",
    "LinearMPC",
    "MPCBackend",
    "MPCSettings",
    "MPCSolveError",
    "box_qp_active_set",
    "discretize",
    "hessian_inverse",
    "mpc_preset",
]


class MPCSolveError(RegulatoryBackendError):
    """The QP solver failed or returned no solution."""


@dataclass(frozen=True, kw_only=True)
class MPCSettings:
    """Settings of the linear MPC backend.

    Attributes:
        name: a label recorded in manifests.
        sample_min: sampling (and re-solve) time, min; must divide the 5-min env step.
        horizon: prediction and control horizon N (steps).
        q: output weights (y_D, x_B).
        r: move-penalty weights (LT, VB) before ``multiplier``.
        multiplier: the regularization multiplier on r (×1, ×10, ×100, ×1000 in the paper).
        discretization: ``"collocation"`` (do-mpc default, the paper) or ``"zoh"``.
        linearization: ``"start"`` linearizes at the episode's start state and MVs (per
            operating point); ``"nominal"`` always at the nominal steady state.
        memory: ``"episode"`` a fresh controller each episode; ``"persistent"`` one
            controller's last move carried across episodes (the reference's reused-MPC
            pattern; an offset-free estimate starts afresh: the plant's state jumps at a
            reset, so the last one-step prediction says nothing of a disturbance);
            ``"cycle"`` a fresh controller every supervisory step (the paper's agent backend).
        offset_free: estimate a constant state disturbance from the one-step prediction
            error and add it to the model (removes the steady-state offset).
        estimate_gain: the offset-free estimate's filter gain, w ← w + gain·(x − x̂), with
            x̂ the one-step prediction including w; 1 takes the last prediction error whole.
            Gain 1 puts the nonlinear plant in a limit cycle after a setpoint change (x_B
            0.031 ↔ 0.009, bottoms flow negative); 0.2 was chosen by measurement (the env
            manual, "The offset-free MPC").
        max_rate: setpoint rate limit in mole fraction/min, or ``None`` (targets as steps).
        solver: any ``qpsolvers`` solver name installed; ``solver_options`` are passed on
            (the defaults are OSQP's: pass ``solver_options=()`` with another solver). The
            dense active-set ``"daqp"`` gives the same six digits ≈ 3× faster.
        mv_bounds: absolute MV bounds, kmol/min.
    """

    name: str = "custom"
    sample_min: float = 5.0
    horizon: int = 20
    q: tuple[float, float] = (1e4, 1e4)
    r: tuple[float, float] = (0.1, 0.1)
    multiplier: float = 1.0
    discretization: Literal["collocation", "zoh"] = "collocation"
    linearization: Literal["start", "nominal"] = "start"
    memory: Literal["episode", "persistent", "cycle"] = "episode"
    offset_free: bool = False
    estimate_gain: float = 0.2
    max_rate: float | None = None
    solver: str = "osqp"
    solver_options: tuple[tuple[str, Any], ...] = (
        ("eps_abs", 1e-11),
        ("eps_rel", 1e-11),
        ("max_iter", 200_000),
        ("polishing", False),
        ("verbose", False),
        ("raise_error", True),
    )
    mv_bounds: tuple[float, float] = (0.0, 10.0)

    def __post_init__(self) -> None:
        checks = {
            "discretization": ("collocation", "zoh"),
            "linearization": ("start", "nominal"),
            "memory": ("episode", "persistent", "cycle"),
        }
        for attr, valid in checks.items():
            if getattr(self, attr) not in valid:
                raise RegulatorySettingsError(
                    f"MPCSettings.{attr}={getattr(self, attr)!r}; valid: {', '.join(valid)}"
                )
        positive = {"sample_min": self.sample_min, "multiplier": self.multiplier}
        if not all(is_finite_real(v) and v > 0 for v in positive.values()):
            raise RegulatorySettingsError(f"MPCSettings: {positive} must be finite and > 0")
        if not (is_count(self.horizon) and self.horizon >= 1):
            raise RegulatorySettingsError(f"MPCSettings.horizon={self.horizon!r}: a whole N >= 1")
        for name in ("q", "r"):
            w = getattr(self, name)
            if len(w) != 2 or not all(is_finite_real(v) and v >= 0 for v in w):
                raise RegulatorySettingsError(f"MPCSettings.{name}={w!r}: two finite weights >= 0")
        if self.offset_free and self.memory == "cycle":
            raise RegulatorySettingsError(  # the estimate was cleared before it ever formed
                "MPCSettings: offset_free=True needs memory 'episode' or 'persistent' (under "
                "'cycle' the controller forgets its last prediction every 5-min cycle)"
            )
        g = self.estimate_gain
        if not (is_finite_real(g) and 0 < g <= 1):
            raise RegulatorySettingsError(f"MPCSettings.estimate_gain={g!r}: a gain in (0, 1]")
        rate = self.max_rate
        if rate is not None and not (is_finite_real(rate) and rate > 0):
            raise RegulatorySettingsError(  # 0 read as "no limiter", a negative one ran away
                f"MPCSettings.max_rate={rate!r}: None or a finite rate > 0 (mole fraction/min)"
            )
        lo, hi = self.mv_bounds
        if not lo < hi:
            raise RegulatorySettingsError(f"MPCSettings.mv_bounds={self.mv_bounds!r}: low < high")

    @property
    def r_effective(self) -> tuple[float, float]:
        return (self.r[0] * self.multiplier, self.r[1] * self.multiplier)


MPC_PRESETS: dict[str, MPCSettings] = {
    # The published C1 baseline: per-OP linearization, fresh controller per episode.
    "paper_c1": MPCSettings(name="paper_c1"),
    # The same, one controller reused across the episodes of an operating point.
    "paper_c1_reused": MPCSettings(name="paper_c1_reused", memory="persistent"),
    # What the paper's C2/C3 ran on: nominal linearization, fresh controller every cycle.
    "paper_agent": MPCSettings(name="paper_agent", linearization="nominal", memory="cycle"),
    # What a control engineer would use today: exact hold, offset-free, 1-min sampling.
    "modern": MPCSettings(
        name="modern", discretization="zoh", offset_free=True, sample_min=1.0, horizon=60
    ),
}


def mpc_preset(name: str, *, multiplier: float | None = None) -> MPCSettings:
    """A preset by name (``MPC_PRESETS``), optionally with another r multiplier."""
    try:
        s = MPC_PRESETS[name]
    except KeyError:
        raise RegulatoryBackendError(
            f"unknown MPC preset {name!r}; valid: {', '.join(MPC_PRESETS)}"
        ) from None
    if multiplier is not None:
        s = replace(s, multiplier=float(multiplier), name=f"{name}_x{multiplier:g}")
    return s


def discretize(lin: Linearization, h: float, method: str) -> tuple[np.ndarray, ...]:
    """(Ad, Bu, Bdd) for the sample time h (min)."""
    A, Bu, Bd = lin.A, lin.B, lin.Bd
    n = A.shape[0]
    Id = np.eye(n)
    if method == "zoh":
        M = np.zeros((n + 4, n + 4))
        M[:n, :n], M[:n, n : n + 2], M[:n, n + 2 :] = A, Bu, Bd
        from scipy.linalg import expm  # scipy loads when a controller is first built

        E = expm(M * h)
        return E[:n, :n], E[:n, n : n + 2], E[:n, n + 2 :]
    Z = h * A
    R = np.linalg.solve(Id - 2 * Z / 3 + Z @ Z / 6, Id + Z / 3)
    G = np.linalg.solve(A.T, (R - Id).T).T  # (R − I) A⁻¹
    return R, G @ Bu, G @ Bd


@dataclass(frozen=True, kw_only=True, eq=False)
class _Condensed:
    Ad: np.ndarray
    Bu: np.ndarray
    Bdd: np.ndarray
    H: Any  # scipy.sparse.csc_matrix
    H_dense: np.ndarray
    M_x: np.ndarray
    M_c: np.ndarray
    M_sp: np.ndarray
    M_prev: np.ndarray
    C: np.ndarray


def _condense(lin: Linearization, s: MPCSettings) -> _Condensed:
    from scipy import sparse  # scipy loads when a controller is first built

    Ad, Bu, Bdd = discretize(lin, s.sample_min, s.discretization)
    C, N, n = lin.C, s.horizon, lin.A.shape[0]
    Phi = np.zeros((2 * N, n))
    Psi = np.zeros((2 * N, n))
    CA = [C]  # C A^k
    for _ in range(N):
        CA.append(CA[-1] @ Ad)
    acc = np.zeros((2, n))
    for k in range(1, N + 1):
        Phi[2 * (k - 1) : 2 * k] = CA[k]
        acc = acc + CA[k - 1]
        Psi[2 * (k - 1) : 2 * k] = acc
    Gam = np.zeros((2 * N, 2 * N))
    CAB = [M @ Bu for M in CA]
    for k in range(1, N + 1):
        for j in range(k):
            Gam[2 * (k - 1) : 2 * k, 2 * j : 2 * j + 2] = CAB[k - 1 - j]
    Q = np.diag(np.tile(s.q, N))
    R = np.diag(np.tile(s.r_effective, N))
    Dm = np.eye(2 * N) - np.eye(2 * N, k=-2)
    E = np.zeros((2 * N, 2))
    E[:2] = np.eye(2)
    T = np.tile(np.eye(2), (N, 1))
    GQ = 2 * Gam.T @ Q
    H = 2 * (Gam.T @ Q @ Gam + Dm.T @ R @ Dm)
    H = 0.5 * (H + H.T)
    # Sparse solvers (OSQP) take CSC without a conversion; dense ones (daqp, quadprog) arrays.
    return _Condensed(
        Ad=Ad,
        Bu=Bu,
        Bdd=Bdd,
        H=sparse.csc_matrix(H),
        H_dense=H,
        M_x=GQ @ Phi,
        M_c=GQ @ Psi,
        M_sp=GQ @ T,
        M_prev=2 * Dm.T @ R @ E,
        C=C,
    )


class LinearMPC:
    """One controller: a linearization, its condensed QP and its memory (u_{−1}, w)."""

    def __init__(
        self, lin: Linearization, settings: MPCSettings, *, qp: _Condensed | None = None
    ) -> None:
        self.lin, self.settings = lin, settings
        self.qp = qp if qp is not None else _condense(lin, settings)
        N = settings.horizon
        lo, hi = settings.mv_bounds
        self._lb = np.tile(lo - lin.u_ss, N)
        self._ub = np.tile(hi - lin.u_ss, N)
        self.reset_memory()

    def reset_memory(self) -> None:
        self.u_prev = np.zeros(2)
        self.w = np.zeros(self.lin.A.shape[0])
        self._last = None  # (dx, u, dd) of the previous solve, for the disturbance estimate

    def solve(
        self, x: np.ndarray, *, feed: tuple[float, float], setpoint: tuple[float, float]
    ) -> np.ndarray:
        """Absolute MVs (LT, VB) for the plant state ``x``; updates the memory (a batch of
        one through :meth:`solve_rows`)."""
        mv, _ = LinearMPC.solve_rows(
            [self],
            np.asarray(x, float)[None],
            feed=np.asarray([feed]),
            setpoint=np.asarray([setpoint]),
        )
        return mv[0]

    @staticmethod
    def solve_rows(
        ctrls: list[LinearMPC], x: np.ndarray, *, feed: np.ndarray, setpoint: np.ndarray
    ) -> tuple[np.ndarray, int]:
        """Absolute MVs (N, 2) for N controllers at the plant states ``x`` (N, 82), feeds
        (N, 2) and setpoints (N, 2); updates each memory. The one solve of every env.

        Controllers sharing one condensed QP (one linearization, e.g. ``paper_agent``) share
        its factorization: H⁻¹ is formed once, each row's unconstrained minimizer is one
        product with it (row by row, so that a row's numbers never depend on the batch).
        Where a minimizer is inside the MV box it is the QP's
        solution (the KKT conditions hold with no active bound). The others go to the
        configured solver (OSQP, the presets' solver, is iterative: on these ill-conditioned
        QPs its answer sits up to ~3e-7 from the exact minimizer in u); with an exact solver
        (``EXACT_SOLVERS``: active-set) they are solved in process by
        :func:`box_qp_active_set`, which agrees with it to rounding. Returns the MVs and the
        number of configured-solver calls.
        """
        x = np.asarray(x, float)
        feed = np.asarray(feed, float)
        setpoint = np.asarray(setpoint, float)
        out = np.empty((len(ctrls), 2))
        groups: dict[int, list[int]] = {}
        for i, c in enumerate(ctrls):
            groups.setdefault(id(c.qp), []).append(i)
        solver_calls = 0
        for idx in groups.values():
            sub = [ctrls[i] for i in idx]
            out[idx], calls = LinearMPC._solve_group(sub, x[idx], feed[idx], setpoint[idx])
            solver_calls += calls
        return out, solver_calls

    @staticmethod
    def _solve_group(ctrls: list[LinearMPC], x, feed, setpoint) -> tuple[np.ndarray, int]:
        """:meth:`solve_rows` for controllers sharing one condensed QP."""
        c0 = ctrls[0]
        lin, qp = c0.lin, c0.qp
        dx = x - lin.x_ss
        dd = feed - lin.d_ss
        for j, ci in enumerate(ctrls):  # the disturbance estimate, per controller
            if ci.settings.offset_free and ci._last is not None:
                px, pu, pd = ci._last
                innovation = dx[j] - (qp.Ad @ px + qp.Bu @ pu + qp.Bdd @ pd + ci.w)
                ci.w = ci.w + ci.settings.estimate_gain * innovation
        w = np.stack([c.w for c in ctrls])
        u_prev = np.stack([c.u_prev for c in ctrls])
        ysp = setpoint - lin.C @ lin.x_ss
        Hinv = hessian_inverse(qp)

        def rows(a, M):  # a stack of (1, k) @ (k, m) products: a row's numbers never depend
            return (a[:, None, :] @ M)[:, 0]  # on the batch (one matmul kernel per row)

        c = rows(dd, qp.Bdd.T) + w
        g = rows(dx, qp.M_x.T) + rows(c, qp.M_c.T) - rows(ysp, qp.M_sp.T)
        g = g - rows(u_prev, qp.M_prev.T)
        U = -rows(g, Hinv)  # H⁻¹ is symmetric
        lb, ub = c0._lb, c0._ub
        inside = np.all((U >= lb) & (U <= ub), axis=1)
        exact_solver = c0.settings.solver in EXACT_SOLVERS
        calls = 0
        for j in np.flatnonzero(~inside):
            u = box_qp_active_set(qp.H_dense, g[j], lb, ub) if exact_solver else None
            if u is None:  # the configured solver
                u = ctrls[j]._solve_qp(g[j])
                calls += 1
            U[j] = u
        u0 = np.clip(U[:, :2], lb[:2], ub[:2])
        for j, ci in enumerate(ctrls):
            ci.u_prev = u0[j]
            ci._last = (dx[j], u0[j], dd[j])
        return lin.u_ss + u0, calls

    def _solve_qp(self, g: np.ndarray) -> np.ndarray:
        """The box-constrained QP ½UᵀHU + gᵀU through the configured qpsolvers solver."""
        import qpsolvers  # the QP stack loads when a controller first solves

        qp, opts = self.qp, dict(self.settings.solver_options)
        try:
            H = qp.H_dense if self.settings.solver in qpsolvers.dense_solvers else qp.H
            U = qpsolvers.solve_qp(
                H, g, lb=self._lb, ub=self._ub, solver=self.settings.solver, **opts
            )
        except Exception as exc:  # solver-specific exception types
            raise MPCSolveError(f"QP solver {self.settings.solver!r} failed: {exc}") from exc
        if U is None or not np.all(np.isfinite(U)):
            raise MPCSolveError(f"QP solver {self.settings.solver!r} returned no solution")
        return U

    def get_memory(self) -> tuple:
        last = None if self._last is None else tuple(a.copy() for a in self._last)
        return (self.u_prev.copy(), self.w.copy(), last)

    def set_memory(self, mem: tuple) -> None:
        self.u_prev, self.w = mem[0].copy(), mem[1].copy()
        self._last = None if mem[2] is None else tuple(a.copy() for a in mem[2])


_FACTORS: dict[int, tuple[_Condensed, np.ndarray]] = {}


def hessian_inverse(qp: _Condensed) -> np.ndarray:
    """H⁻¹ from its Cholesky factor, once per condensed QP (shared by every column): the N
    unconstrained minimizers are then one matrix product."""
    got = _FACTORS.get(id(qp))
    if got is None or got[0] is not qp:
        from scipy.linalg import cho_factor, cho_solve

        n = qp.H_dense.shape[0]
        got = _FACTORS[id(qp)] = (qp, cho_solve(cho_factor(qp.H_dense), np.eye(n)))
    return got[1]


#: the KKT check's tolerance on the bound multipliers, relative to the largest |g|
KKT_REL_TOL = 1e-9

#: qpsolvers backends that return the exact minimizer (active-set): the batched solve may use
#: its own active-set method for them and still match the single env to rounding
EXACT_SOLVERS = ("daqp", "quadprog")


def box_qp_active_set(
    H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, *, max_iter: int = 50
) -> np.ndarray | None:
    """min ½UᵀHU + gᵀU subject to lb ≤ U ≤ ub (H positive definite), by the primal-dual
    active-set method: guess the bounds that bind from U − μ/diag(H) (μ = HU + g), solve the
    free variables exactly, repeat until the guess repeats. The answer is returned only if
    it meets the KKT conditions (then it is the unique minimizer, to rounding); otherwise
    None. Exact where OSQP is iterative: equal to its solution to OSQP's tolerance.
    """
    n = len(g)
    d = np.diag(H)
    U = np.clip(np.linalg.solve(H, -g), lb, ub)
    lo = hi = None
    for _ in range(max_iter):
        mu = H @ U + g
        trial = U - mu / d
        new_lo, new_hi = trial < lb, trial > ub
        if lo is not None and np.array_equal(new_lo, lo) and np.array_equal(new_hi, hi):
            break
        lo, hi = new_lo, new_hi
        free = ~(lo | hi)
        U = np.where(lo, lb, np.where(hi, ub, 0.0))
        if free.any():
            rhs = -(g[free] + H[np.ix_(free, ~free)] @ U[~free])
            U[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
    else:
        return None
    mu = H @ U + g
    tol = KKT_REL_TOL * max(1.0, float(np.abs(g).max()))
    free = ~(lo | hi)
    ok = (
        np.all(U[free] >= lb[free] - 1e-12)
        and np.all(U[free] <= ub[free] + 1e-12)
        and np.all(mu[lo] >= -tol)
        and np.all(mu[hi] <= tol)
        and n > 0
    )
    return U if ok else None


# Linearizations and condensed QPs, built once per (settings, linearization point).
_CONTROLLERS: dict[tuple, tuple[Linearization, _Condensed]] = {}


def _point_key(x: np.ndarray, mv, feed) -> tuple:
    return (np.asarray(x, float).tobytes(), tuple(map(float, mv)), tuple(map(float, feed)))


class MPCBackend:
    """Linear MPC over the compiled regulatory tick for N ≥ 1 columns (rows); MVs held
    between solves (ZOH). Row i has its own controller ``controllers[i]`` (sharing the
    condensed QP of its linearization), controller state ``z[i]`` and MVs ``mv[i]``."""

    name = "mpc"

    def __init__(
        self,
        model: ColumnAModel,
        *,
        settings: MPCSettings | None = None,
        tick: TickSettings | None = None,
        nominal_state: np.ndarray,
        n_rows: int = 1,
    ) -> None:
        self.model = model
        self.settings = settings or MPC_PRESETS["paper_c1"]
        self.tick = tick or TickSettings()
        self._nominal = np.asarray(nominal_state, float)
        ratio = self.settings.sample_min / self.tick.dt_min
        if not is_whole(ratio):
            raise RegulatoryBackendError("MPC sample_min must be a whole number of ticks")
        self._ticks_per_sample = int(round(ratio))
        self.controllers: list[LinearMPC | None] = [None] * n_rows
        self.z = np.zeros((n_rows, N_CONTROLLER))
        self.mv = np.zeros((n_rows, 2))
        rate = self.settings.max_rate
        hold = LoopParams(mv_bounds=self.settings.mv_bounds, max_rate=1e9 if rate is None else rate)
        self._p0 = loop_vector(req=(0, 0), feed=(0, 0, 0), loops=hold, dt_min=self.tick.dt_min)

    def _controller_for(self, x0, mv0, feed) -> LinearMPC:
        p = self.model.params
        if self.settings.linearization == "nominal":
            x_l, mv_l, d_l = self._nominal, (p.L0, p.V0), (p.F0, 0.5, p.qF0)
        else:
            x_l, mv_l, d_l = x0, mv0, feed
        key = (self.model, dataclasses.astuple(self.settings), _point_key(x_l, mv_l, d_l))
        cached = _CONTROLLERS.get(key)
        if cached is None:
            lin = linearize(self.model, x_l, np.array([*mv_l, *d_l], float))
            cached = _CONTROLLERS[key] = (lin, _condense(lin, self.settings))
        return LinearMPC(cached[0], self.settings, qp=cached[1])

    def reset_row(
        self,
        i: int,
        *,
        x0: np.ndarray,
        mv0: tuple[float, float],
        setpoint: tuple[float, float],
        feed: tuple[float, float, float],
    ) -> None:
        old = self.controllers[i]
        ctrl = self.controllers[i] = self._controller_for(x0, mv0, feed)
        if self.settings.memory == "persistent" and old is not None and old.qp is ctrl.qp:
            # the move (a deviation from this linearization: not carried to another OP's);
            # not the estimate across a reset
            u_prev, _, _ = old.get_memory()
            ctrl.set_memory((u_prev, np.zeros_like(ctrl.w), None))
        self.mv[i] = mv0
        self.z[i] = ControllerState(
            v=tuple(float(v) for v in mv0),
            e_prev=(0.0, 0.0),
            limiter=tuple(setpoint),
            filtered=tuple(setpoint),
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
        """``n_ticks`` ticks of ``rows`` (see ``PIBackend.step``): a solve of every row's
        QP at each sample, the MVs held over the sample's ticks. A row whose ticks fail
        stops there (its later samples are NaN)."""
        ctrls = [self.controllers[i] for i in rows]
        if any(c is None for c in ctrls):
            raise RegulatoryBackendError("MPCBackend.step before reset")
        k_s = self._ticks_per_sample
        if n_ticks % k_s:
            raise RegulatoryBackendError(
                f"an env step of {n_ticks} ticks is not a whole number of {k_s}-tick MPC samples"
            )
        # a solve replaces a controller's memory arrays, never writes into them: references
        # are the snapshot
        memory = [(c.u_prev, c.w, c._last) for c in ctrls]
        mv = self.mv[rows].copy()
        if self.settings.memory == "cycle":
            for c in ctrls:
                c.reset_memory()
        P = loop_rows(self._p0, requested, feeds)
        try:
            return self._samples(
                np.asarray(rows), ctrls, np.array(X, float), P, n_ticks // k_s, plant
            )
        except MPCSolveError:  # no row moved: every controller as it was before the step
            for c, mem in zip(ctrls, memory, strict=True):
                c.u_prev, c.w, c._last = mem
            self.mv[rows] = mv
            raise

    def _samples(self, rows, ctrls, X, P, n_samples, plant) -> BlockResult:
        k_s, n = self._ticks_per_sample, len(rows)
        Z = self.z[rows].copy()
        traj = np.full((n, len(TRAJ_FIELDS), n_samples * k_s), np.nan)
        errors: list = [None] * n
        redone = np.zeros(n, bool)
        cert = np.full(n, np.nan)
        lo, hi = np.full((n, len(TRAJ_FIELDS)), np.inf), np.full((n, len(TRAJ_FIELDS)), -np.inf)
        alive = np.arange(n)
        for s in range(n_samples):
            if not len(alive):
                break
            # the limiter (if any) runs inside the block; the MPC sees its held value
            sp = P[alive, 0:2] if self.settings.max_rate is None else Z[alive, 4:6]
            mv, _ = LinearMPC.solve_rows(
                [ctrls[j] for j in alive], X[alive], feed=P[alive, 2:4], setpoint=sp
            )
            self.mv[rows[alive]] = mv
            Z[alive, 0:2] = mv
            g = None if plant is None else [plant[j] for j in alive]
            out = run_ticks(self.model, self.tick, X[alive], Z[alive], P[alive], k_s, plant=g)
            traj[alive, :, s * k_s : (s + 1) * k_s] = out.traj
            redone[alive] |= out.redone
            cert[alive] = np.fmax(cert[alive], out.certificate)
            # the step's extremes from the blocks' (a NaN field stays NaN: as extremes(traj))
            lo[alive], hi[alive] = np.minimum(lo[alive], out.lo), np.maximum(hi[alive], out.hi)
            ok = np.array([e is None for e in out.errors])
            for j, e in zip(alive, out.errors, strict=True):
                errors[j] = e
            X[alive[ok]], Z[alive[ok]] = out.x[ok], out.z[ok]
            alive = alive[ok]
        self.z[rows[alive]] = Z[alive]
        failed = [j for j in range(n) if errors[j] is not None]  # NaN from there on
        X[failed], lo[failed], hi[failed] = np.nan, np.nan, np.nan
        return BlockResult(
            x=X, z=Z, traj=traj, errors=errors, lo=lo, hi=hi, redone=redone, certificate=cert
        )

    @property
    def ticks_per_sample(self) -> int:
        return self._ticks_per_sample

    @property
    def controller(self) -> LinearMPC | None:
        """Row 0's controller (the single env's): its linearization, condensed QP, memory."""
        return self.controllers[0]

    def get_row(self, i: int) -> tuple:
        ctrl = self.controllers[i]
        mem = None if ctrl is None else ctrl.get_memory()
        return (self.z[i].copy(), tuple(float(v) for v in self.mv[i]), mem, ctrl)

    def set_row(self, i: int, state: tuple) -> None:
        if len(state) != 4:
            raise RegulatoryBackendError(
                "set_state: the state is another backend's (PI's); this env runs the MPC"
            )
        z, mv, mem, ctrl = state
        self.z[i], self.mv[i] = np.asarray(z, float), mv
        own = self.controllers[i]
        if ctrl is None:
            self.controllers[i] = None
        elif own is None or own.qp is not ctrl.qp or own.settings != ctrl.settings:
            # a private controller sharing the immutable matrices: forks never touch the parent
            self.controllers[i] = LinearMPC(ctrl.lin, ctrl.settings, qp=ctrl.qp)
        if ctrl is not None and mem is not None:  # the row's own controller: restored in place
            self.controllers[i].set_memory(mem)
