"""The regulatory tick, compiled: rate limiter → setpoint filter → two PI loops → static
decoupler → MV clamp → LV level loops (ZOH) → one tick of the plant (SPEC §3.1).

:func:`build_tick` is one tick as a CasADi SX function; :mod:`.batch_block` compiles it into
the kernel every env steps on (N columns a call); both backends run through it. The PI
backend uses the loops; the MPC
backend holds its computed MVs by setting the PI gains to zero with the MVs as the bias, so a
"hold" is the same compiled code with ``Kp = Ki = Kd = 0``.

Within a tick the inputs are held (zero-order hold): D and B from the holdups at the tick's
start, LT and VB from the loops. The plant is advanced with classical RK4 on ``substeps``
sub-intervals (h = 0.025 min by default), which agrees with CVODES to ~1e-6 over the whole MV
box. RK4 is explicit, so every block carries a stability certificate: at the first tick of
each group of ten the Gershgorin bound h·max_i Σ_j |∂f_i/∂x_j| (held inputs) must stay inside
the half-disc of radius ``RK4_SAFE_RADIUS`` that RK4's stability region contains. Across the MV
box at every operating point it is ≤ 2.0 (``tests/test_tick_integrator.py``); where it is not
(a nearly drained holdup), the block is redone with CVODES (BDF, implicit) and the fall-back is
reported. ``method="cvodes"`` uses CVODES for every tick (reference grade, ≈ 60× slower).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from ..errors import IntegrationError, InvalidInputError, NonPhysicalStateError
from ..model import IDX_XB, IDX_YD, ColumnAModel
from ..simulator import sundials_reason
from ..spec import STEP_MIN
from ..tolerances import is_whole
from ..validation import is_count, is_finite_real

__all__ = [
    "G_FIELDS",
    "N_CONTROLLER",
    "P_FIELDS",
    "TRAJ_FIELDS",
    "ControllerState",
    "LoopParams",
    "TickBlock",
    "TickSettings",
    "build_tick",
    "loop_rows",
    "loop_vector",
    "tick_block",
]

#: RK4's stability region contains the closed left half-disc of this radius (checked in the
#: tests); the Gershgorin certificate must stay inside it.
RK4_SAFE_RADIUS = 2.5

#: Per-tick trajectory rows returned by a block. State-derived entries are at the tick's end;
#: flows are the ones applied during the tick; sp_* are the rate-limited setpoints (before
#: any setpoint filter), the ones IAE-against-setpoint is measured on.
TRAJ_FIELDS = (
    "y_D",
    "x_B",
    "LT",
    "VB",
    "D",
    "B",
    "M_D",
    "M_B",
    "x_min",
    "x_max",
    "L_min",
    "sp_y_D",
    "sp_x_B",
    "M_min",
)
N_CONTROLLER = 8  # v_top, v_bot, e_prev_top, e_prev_bot, limiter_y, limiter_x, filter_y, filter_x
P_FIELDS = (
    "req_y",
    "req_x",
    "F",
    "zF",
    "qF",
    "Kp_t",
    "Ki_t",
    "Kd_t",
    "Kp_b",
    "Ki_b",
    "Kd_b",
    "max_rate",
    "filter_a",
    "mv_lo",
    "mv_hi",
    "D11",
    "D12",
    "D21",
    "D22",
    "bias_L",
    "bias_V",
)
#: Extra parameters of the *general* tick (appended to ``P_FIELDS``): the plant's true
#: constants (``model.SYMBOLIC_PARAMS``) and feed quality, and the analyzer values the loops
#: see instead of the true compositions when ``use_meas`` is 1. The default tick has none of
#: these, so its compiled code (and every published number) is unchanged.
G_FIELDS = ("alpha", "tau_L", "M0", "qF_plant", "use_meas", "meas_y", "meas_x")


@dataclass(frozen=True, kw_only=True)
class TickSettings:
    """How a regulatory tick is integrated.

    Attributes:
        dt_min: tick length (min); 0.05 min = 3 s as in the reference.
        substeps: sub-intervals per tick (2 → h = 0.025 min).
        method: ``"rk4"`` (compiled explicit RK4 with a per-block stability certificate and a
            CVODES fall-back, the default; needs a C compiler) or ``"cvodes"`` (CVODES BDF
            per tick at rtol 1e-8: reference grade, ≈ 60× slower).
    """

    dt_min: float = 0.05
    substeps: int = 2
    method: Literal["rk4", "cvodes"] = "rk4"

    def __post_init__(self) -> None:
        # a tick that does not divide the 5-min step would integrate 4.97 or 5.01 min per
        # step while the env's clock says 5
        if not (is_finite_real(self.dt_min) and self.dt_min > 0) or not is_whole(
            STEP_MIN / self.dt_min
        ):
            raise InvalidInputError(
                "tick.dt_min",
                f"{self.dt_min!r} min must be > 0 and divide the {STEP_MIN:g}-min step",
            )
        if not (is_count(self.substeps) and self.substeps >= 1):
            raise InvalidInputError("tick.substeps", f"{self.substeps!r}: a whole number >= 1")
        if self.method not in ("rk4", "cvodes"):
            raise InvalidInputError("tick.method", f"{self.method!r}: 'rk4' or 'cvodes'")


@dataclass(frozen=True, kw_only=True)
class LoopParams:
    """Numbers that configure the two loops for one block call (PI form, SPEC §3.2)."""

    Kp: tuple[float, float] = (0.0, 0.0)
    Ki: tuple[float, float] = (0.0, 0.0)
    Kd: tuple[float, float] = (0.0, 0.0)
    max_rate: float = 1e9  # mole fraction / min; effectively no limiter
    filter_tau_min: float = 0.0  # 0: no setpoint filter
    mv_bounds: tuple[float, float] = (0.0, 10.0)
    decoupler: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 1.0)
    decoupler_bias: tuple[float, float] = (2.70629, 3.20629)


@dataclass(frozen=True)
class ControllerState:
    """The evolving part of the regulatory layer (a value: copy-free snapshots).

    ``v`` is the integral contribution Ki·∫e (seeded with the bias for a bumpless start),
    ``limiter`` the rate-limited setpoints held, ``filtered`` the setpoint filter's output.
    """

    v: tuple[float, float]
    e_prev: tuple[float, float]
    limiter: tuple[float, float]
    filtered: tuple[float, float]

    def as_array(self) -> np.ndarray:
        return np.array([*self.v, *self.e_prev, *self.limiter, *self.filtered], dtype=float)

    @classmethod
    def from_array(cls, z: np.ndarray) -> ControllerState:
        z = [float(a) for a in np.asarray(z).ravel()]
        return cls(v=(z[0], z[1]), e_prev=(z[2], z[3]), limiter=(z[4], z[5]), filtered=(z[6], z[7]))


def _clip(u, lo, hi):
    return ca.fmin(ca.fmax(u, lo), hi)


def _rk4(f, x, u, h: float, n: int):
    hs = h / n
    for _ in range(n):
        k1 = f(x, u)
        k2 = f(x + hs / 2 * k1, u)
        k3 = f(x + hs / 2 * k2, u)
        k4 = f(x + hs * k3, u)
        x = x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _plant_functions(model: ColumnAModel, general: bool, G: dict | None):
    """(f(x, U), summary(x, U), jacobian(x, U)) of the plant the tick integrates: the model's
    constants, or (general) the parametric plant at the tick's ``G_FIELDS``."""
    if not general:
        jac = ca.Function("jac_open", [model.X, model.U], [ca.jacobian(model.ode_open, model.X)])
        return model.f_open, model.state_summary, jac
    f_par, s_par = model.parametric
    theta = ca.vertcat(G["alpha"], G["tau_L"], G["M0"])
    # expressions in the tick's own symbols (theta is part of its p)
    return (
        lambda x, u: f_par(x, u, theta),
        lambda x, u: s_par(x, u, theta),
        lambda x, u: ca.jacobian(f_par(x, u, theta), x),
    )


def build_tick(
    model: ColumnAModel, s: TickSettings, *, with_bound: bool = False, general: bool = False
) -> ca.Function:
    """One regulatory tick as an SX function (x, z, p) → (xn, zn, traj, bound); ``bound``
    is the Gershgorin certificate when ``with_bound``, else 0. ``general``: ``p`` also holds
    ``G_FIELDS`` (plant constants, the plant's feed quality, analyzer values for the loops)."""
    dt = s.dt_min
    x = ca.SX.sym("x", model.n_states)
    z = ca.SX.sym("z", N_CONTROLLER)
    p = ca.SX.sym("p", len(P_FIELDS) + (len(G_FIELDS) if general else 0))
    parts = ca.vertsplit(p)
    P = dict(zip(P_FIELDS, parts[: len(P_FIELDS)], strict=True))
    G = dict(zip(G_FIELDS, parts[len(P_FIELDS) :], strict=True)) if general else None
    f_plant, summary, jac = _plant_functions(model, general, G)
    v_t, v_b, ep_t, ep_b, lim_y, lim_x, fil_y, fil_x = ca.vertsplit(z)
    # 3. rate limiter, 4. first-order setpoint filter
    step = P["max_rate"] * dt
    lim_y = lim_y + _clip(P["req_y"] - lim_y, -step, step)
    lim_x = lim_x + _clip(P["req_x"] - lim_x, -step, step)
    fil_y = fil_y + P["filter_a"] * (lim_y - fil_y)
    fil_x = fil_x + P["filter_a"] * (lim_x - fil_x)
    # 5. PI(D): top direct-acting on y_D, bottom reverse-acting on x_B
    lo, hi = P["mv_lo"], P["mv_hi"]
    y_seen, x_seen = x[IDX_YD], x[IDX_XB]
    if general:  # the loops on the analyzers (held between samples) or on the truth
        y_seen = ca.if_else(G["use_meas"] > 0.5, G["meas_y"], y_seen)
        x_seen = ca.if_else(G["use_meas"] > 0.5, G["meas_x"], x_seen)
    e_t = fil_y - y_seen
    e_b = x_seen - fil_x
    u_t = P["Kp_t"] * e_t + v_t + P["Kd_t"] * (e_t - ep_t) / dt
    u_b = P["Kp_b"] * e_b + v_b + P["Kd_b"] * (e_b - ep_b) / dt
    wind_t = ca.logic_or(ca.logic_and(u_t > hi, e_t > 0), ca.logic_and(u_t < lo, e_t < 0))
    wind_b = ca.logic_or(ca.logic_and(u_b > hi, e_b > 0), ca.logic_and(u_b < lo, e_b < 0))
    v_t = ca.if_else(wind_t, v_t, v_t + P["Ki_t"] * dt * e_t)
    v_b = ca.if_else(wind_b, v_b, v_b + P["Ki_b"] * dt * e_b)
    LT_pid, VB_pid = _clip(u_t, lo, hi), _clip(u_b, lo, hi)
    # 6. static decoupler in deviation form around its bias, then the physical MV clamp
    dL, dV = LT_pid - P["bias_L"], VB_pid - P["bias_V"]
    LT = _clip(P["bias_L"] + P["D11"] * dL + P["D12"] * dV, lo, hi)
    VB = _clip(P["bias_V"] + P["D21"] * dL + P["D22"] * dV, lo, hi)
    # 7. LV closure from the holdups at the tick's start (ZOH)
    D, B = model.level_law(x)
    qF = G["qF_plant"] if general else P["qF"]
    U = ca.vertcat(LT, VB, D, B, P["F"], P["zF"], qF)
    # 9. one tick of the plant
    xn = _rk4(f_plant, x, U, dt, s.substeps)
    # Stability certificate of the explicit step (see TickBlock): h·max_i Σ_j |∂f_i/∂x_j|
    # bounds h·|λ| for every eigenvalue of the held-input Jacobian (Gershgorin).
    bound = (dt / s.substeps) * ca.mmax(ca.sum2(ca.fabs(jac(x, U)))) if (with_bound) else ca.SX(0.0)
    zn = ca.vertcat(v_t, v_b, e_t, e_b, lim_y, lim_x, fil_y, fil_x)
    y_D, x_B, M_D, M_B, x_min, x_max, L_min, M_min = ca.vertsplit(summary(xn, U))
    traj = ca.vertcat(y_D, x_B, LT, VB, D, B, M_D, M_B, x_min, x_max, L_min, lim_y, lim_x, M_min)
    return ca.Function(
        "tick", [x, z, p], [xn, zn, traj, bound], ["x", "z", "p"], ["xn", "zn", "traj", "bound"]
    )


class TickBlock:
    """``n`` regulatory ticks of one column with CVODES integrating the plant: the RK4
    certificate's fall-back and ``method="cvodes"`` (the compiled RK4 ticks of every env run
    in :mod:`.batch_block`). ``block(x, z, p)`` → (x_end, z_end, traj (len(TRAJ_FIELDS), n));
    ``general``: the tick of :func:`build_tick` with ``G_FIELDS`` appended to ``p``.
    """

    def __init__(
        self, model: ColumnAModel, settings: TickSettings, n_ticks: int, *, general: bool = False
    ) -> None:
        self.model, self.settings, self.n_ticks = model, settings, n_ticks
        self.general = general
        self._tick = build_tick(model, settings, general=general)
        self._cvodes = self._build_cvodes(model, settings, general)

    def __call__(self, x: np.ndarray, z: np.ndarray, p: np.ndarray):
        return self.cvodes(x, z, p)

    @staticmethod
    def _build_cvodes(model: ColumnAModel, s: TickSettings, general: bool) -> ca.Function:
        if general:  # p = (U, theta)
            f_par, _ = model.parametric
            theta = ca.SX.sym("theta", 3)
            dae = {
                "x": model.X,
                "p": ca.vertcat(model.U, theta),
                "ode": f_par(model.X, model.U, theta),
            }
        else:
            dae = {"x": model.X, "p": model.U, "ode": model.ode_open}
        return ca.integrator(
            "tick_cvodes",
            "cvodes",
            dae,
            0.0,
            s.dt_min,
            {
                "reltol": 1e-8,
                "abstol": 1e-10,
                "error_on_fail": True,
                "disable_internal_warnings": True,
            },
        )

    def cvodes(self, x, z, p):
        """The block with CVODES integrating the plant (the certificate's fall-back)."""
        # The tick function computes the controller; CVODES integrates the plant from that U.
        rows = []
        m = self.model
        for k in range(self.n_ticks):
            _, zn, traj, _ = self._tick(x, z, p)
            traj = np.asarray(traj).ravel()
            D, B = (float(v) for v in m.level_flows(x))
            U = [traj[2], traj[3], D, B, p[2], p[3], self._plant_qF(p)]
            try:
                xn = np.asarray(self._cvodes(x0=x, p=[*U, *self._theta(p)])["xf"]).ravel()
            except RuntimeError as exc:
                raise IntegrationError(
                    f"CVODES failed on tick {k} of a block: {sundials_reason(exc)}",
                    t=k * self.settings.dt_min,
                    state=x,
                ) from None
            if not np.all(np.isfinite(xn)) or xn[m.n_states // 2 :].min() <= 0.0:
                raise NonPhysicalStateError(
                    f"a holdup drained during tick {k} of a block",
                    t=k * self.settings.dt_min,
                    state=x,
                )
            traj = self._state_rows(xn, U, traj, p)
            rows.append(traj)
            x, z = xn, np.asarray(zn).ravel()
        return x, z, np.column_stack(rows)

    def _theta(self, p) -> list:
        n = len(P_FIELDS)
        return [float(v) for v in p[n : n + 3]] if self.general else []

    def _plant_qF(self, p) -> float:
        return float(p[len(P_FIELDS) + 3]) if self.general else float(p[4])

    def _state_rows(self, xn: np.ndarray, U: list, traj: np.ndarray, p=None) -> np.ndarray:
        traj = traj.copy()
        if self.general:
            summary = self.model.parametric[1](xn, U, self._theta(p))
        else:
            summary = self.model.state_summary(xn, U)
        traj[[0, 1, 6, 7, 8, 9, 10, 13]] = np.asarray(summary).ravel()
        return traj


_BLOCKS: dict[tuple, TickBlock] = {}


def tick_block(
    model: ColumnAModel, settings: TickSettings, n_ticks: int, *, general: bool = False
) -> TickBlock:
    """The cached CVODES block for (model, settings, n_ticks, general); built once per
    process."""
    key = (model, settings, n_ticks, general)  # the model itself: an id can be reused
    blk = _BLOCKS.get(key)
    if blk is None:
        blk = _BLOCKS[key] = TickBlock(model, settings, n_ticks, general=general)
    return blk


def loop_vector(
    *, req: tuple[float, float], feed: tuple[float, float, float], loops: LoopParams, dt_min: float
) -> np.ndarray:
    """Pack the block's parameter vector (order of ``P_FIELDS``)."""
    tau = loops.filter_tau_min
    a = 1.0 if tau <= 0 else dt_min / (tau + dt_min)  # SIMC-2DoF filter coefficient
    return np.array(
        [
            req[0],
            req[1],
            *feed,
            loops.Kp[0],
            loops.Ki[0],
            loops.Kd[0],
            loops.Kp[1],
            loops.Ki[1],
            loops.Kd[1],
            loops.max_rate,
            a,
            *loops.mv_bounds,
            *loops.decoupler,
            *loops.decoupler_bias,
        ],
        dtype=float,
    )


def loop_rows(p0: np.ndarray, requested: np.ndarray, feeds: np.ndarray) -> np.ndarray:
    """The parameter rows (R, len(P_FIELDS)) of R columns: ``p0`` (a :func:`loop_vector`)
    with each row's requested setpoints (R, 2) and feed (R, 3)."""
    P = np.empty((len(requested), len(p0)))
    P[:], P[:, 0:2], P[:, 2:5] = p0, requested, feeds
    return P
