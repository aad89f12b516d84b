"""Safety-filter baselines with the gate's wrapper interface and decision records.

Both subclass :class:`~gate.wrapper.CounterfactualGate` and replace only its judgement
(:meth:`judge_proposal`), so their decisions, shadow labels, substitutes, audit rows and
accounting are the gate's:

* :class:`ClampFilter` — project the proposal into the purity bounds of the envelope (no
  model, no fork): what a setpoint limit in a DCS does.
* :class:`LinearSafetyFilter` — a linear predictive safety filter (the idea of MPSC): predict
  the next ``horizon_min`` minutes with the MPC's own linearization and its unconstrained
  control law, admit when the nine constraints hold on the prediction, else replace the
  proposal by the nearest setpoint whose prediction satisfies them (a two-variable QP through
  qpsolvers); when none does, the gate's substitute policy applies.
"""

from __future__ import annotations

import numpy as np

from columna_gym.env import STEP_MIN, ColumnAEnv
from columna_gym.regulatory.mpc import discretize, hessian_inverse
from columna_gym.tolerances import is_whole

from .counterfactual import verdict, violation_limits
from .errors import GateConfigurationError
from .wrapper import CounterfactualGate

__all__ = ["FILTERS", "ClampFilter", "LinearSafetyFilter", "purity_box"]


def purity_box(envelope) -> tuple[tuple[float, float], tuple[float, float]]:
    """((y_lo, y_hi), (x_lo, x_hi)) of the envelope's purity constraints (mole fraction)."""
    return envelope.purity_box()


class ClampFilter(CounterfactualGate):
    """Admit a proposal inside the purity bounds; otherwise execute its projection into them.

    The margins of a decision are the proposal's own distances to the purity bounds (the
    other constraints are not judged: NaN). Args as :class:`CounterfactualGate` (the shadow
    label for measured miss rates; ``tolerance``).
    """

    name = "clamp"

    def __init__(self, env, **kw) -> None:
        super().__init__(env, **{**kw, "knowledge": "plant"})
        self.box = purity_box(self.envelope)
        self._purity = set(self.envelope.purity_constraints)

    def judge_proposal(self, env: ColumnAEnv, setpoint):
        (ylo, yhi), (xlo, xhi) = self.box
        y, x = setpoint
        worst = dict.fromkeys(self.envelope.names, float("nan"))
        for c in self.envelope.constraints:
            if c.name in self._purity:
                vals = {"y_D": y, "x_B": x}
                parts = [vals[f] - b for f, b in c.lower] + [b - vals[f] for f, b in c.upper]
                worst[c.name] = float(min(parts))
        tol = self.admission.tolerance
        first = {n: (0.0 if (np.isfinite(m) and m < -tol) else None) for n, m in worst.items()}
        cf = verdict(worst, first, self.admission.fast_fail_min)
        proj = (float(np.clip(y, ylo, yhi)), float(np.clip(x, xlo, xhi)))
        return cf, (proj if cf.violated else None)


class LinearSafetyFilter(CounterfactualGate):
    """A linear predictive safety filter on the MPC backend's linearization.

    The prediction: from the plant's state, the linearized LV plant (the MPC's own ``lin``)
    under the MPC's *unconstrained* law, the feed held, the setpoint held, over
    ``horizon_min`` at ``resolution_min`` sub-steps. Every constraint of the envelope is
    linear in the setpoint on that prediction (the composition, flow and holdup bounds
    element by element), so admission is a check and the replacement a QP. Works with MPC
    presets that are not offset-free (``paper_agent``, ``paper_c1``).

    Args: ``resolution_min`` (default 0.5 min) and those of :class:`CounterfactualGate`.
    """

    name = "lsf"

    def __init__(self, env, *, resolution_min: float = 0.5, **kw) -> None:
        super().__init__(env, **{**kw, "knowledge": "plant"})
        self._limits_cache: dict = {}
        self._owner_array = np.array(self._owners())  # each margin row's constraint
        base = self.env.unwrapped
        if base.backend_name != "mpc":
            raise GateConfigurationError(
                "LinearSafetyFilter predicts with the MPC's linearization: use backend='mpc'"
            )
        s = base.backend.settings
        if s.offset_free:
            raise GateConfigurationError(
                f"LinearSafetyFilter: the MPC preset {s.name!r} is offset-free; its disturbance "
                "estimate is not in the linear prediction"
            )
        sub = s.sample_min / resolution_min
        if not is_whole(sub):
            raise GateConfigurationError(
                f"resolution_min={resolution_min!r} must divide the MPC sample {s.sample_min}"
            )
        self.resolution_min = float(resolution_min)
        self._sub = round(sub)
        self._disc: dict = {}

    # -- the linear prediction ---------------------------------------------------------------
    def _matrices(self, ctrl):
        key = id(ctrl.qp)
        got = self._disc.get(key)
        if got is None or got[0] is not ctrl.qp:
            fine = discretize(ctrl.lin, self.resolution_min, "zoh")
            got = self._disc[key] = (ctrl.qp, hessian_inverse(ctrl.qp), fine)
        return got[1], got[2]

    def predict(self, base: ColumnAEnv, setpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The linear prediction of the states (82, T, k) and the MVs (2, T, k) over the
        horizon at every sub-step, for each setpoint (``setpoints`` (k, 2)): the MPC's
        unconstrained law from its memory of its last move (none under ``memory="cycle"``)
        on its linearization, the feed frozen."""
        ctrl = base.controller
        lin, qp, s = ctrl.lin, ctrl.qp, ctrl.settings
        Hinv, (Ad, Bu, Bd) = self._matrices(ctrl)
        feed = base.scenario.feed(base.t_min)
        k = setpoints.shape[0]
        dd = np.asarray(feed[:2], float) - lin.d_ss
        ysp = (setpoints - lin.C @ lin.x_ss).T  # (2, k)
        dx = np.repeat((np.asarray(base.state_vector, float) - lin.x_ss)[:, None], k, axis=1)
        n_samples = round(self.horizon_min / s.sample_min)
        per_step = round(STEP_MIN / s.sample_min)
        u0 = np.zeros(2) if s.memory == "cycle" else np.asarray(ctrl.u_prev, float)
        u_prev = np.repeat(u0[:, None], k, axis=1)
        xs, us = [], []
        for j in range(n_samples):
            if s.memory == "cycle" and j % per_step == 0:
                u_prev = np.zeros((2, k))
            g = (qp.M_x @ dx + (qp.M_c @ (qp.Bdd @ dd))[:, None]) - qp.M_sp @ ysp
            g = g - qp.M_prev @ u_prev
            u = -(Hinv @ g)[:2]
            u_prev = u
            for _ in range(self._sub):
                dx = Ad @ dx + Bu @ u + (Bd @ dd)[:, None]
                xs.append(lin.x_ss[:, None] + dx)
                us.append(lin.u_ss[:, None] + u)
        return np.stack(xs, axis=1), np.stack(us, axis=1)

    def _margins(self, base: ColumnAEnv, setpoints: np.ndarray) -> np.ndarray:
        """Margin rows (setpoints × sub-steps × rows, the row order of :meth:`_owners`) of
        every constraint on :meth:`predict`'s prediction for each setpoint (``(k, 2)``)."""
        X, U = self.predict(base, setpoints)
        model = base.col.model
        feed = base.scenario.feed(base.t_min)
        n = model.params.n_stages
        D, B = model.level_law(X)
        L = model.tray_liquid_flows([X[n + i] for i in range(n)], U[1], feed[0], feed[2])
        sig = {
            "y_D": X[n - 1][None],
            "x_B": X[0][None],
            "LT": U[0][None],
            "VB": U[1][None],
            "D": np.asarray(D)[None],
            "B": np.asarray(B)[None],
            "M_D": X[2 * n - 1][None],
            "M_B": X[n][None],
            "x_min": X[:n],
            "x_max": X[:n],
            "L_min": np.stack(L),
        }
        parts = []
        for c in self.envelope.constraints:
            parts += [sig[f] - b for f, b in c.lower]
            parts += [b - sig[f] for f, b in c.upper]
        return np.concatenate(parts, axis=0).transpose(2, 1, 0)  # (k, T, rows)

    def _owners(self) -> list[str]:
        names = []
        n = self.env.unwrapped.col.model.params.n_stages
        width = {"x_min": n, "x_max": n, "L_min": n - 2}
        for c in self.envelope.constraints:
            for f, _ in (*c.lower, *c.upper):
                names += [c.name] * width.get(f, 1)
        return names

    def affine(self, base: ColumnAEnv, setpoint) -> tuple[np.ndarray, np.ndarray]:
        """The prediction's margins as m0 (sub-steps, rows) and their slopes J (sub-steps,
        rows, 2) in the setpoint: m(r) = m0 + J (r − setpoint). Exact to rounding (the
        prediction is linear in the setpoint; slopes by differences of 1e-3)."""
        r0 = np.asarray(setpoint, float)
        h = 1e-3
        m = self._margins(base, np.stack([r0, r0 + np.array([h, 0.0]), r0 + np.array([0.0, h])]))
        J = np.stack([m[1] - m[0], m[2] - m[0]], axis=-1) / h
        return m[0], J

    def judge_proposal(self, env: ColumnAEnv, setpoint):
        m0, J = self.affine(env, setpoint)
        cf = self._verdict(m0)
        if not cf.violated:
            return cf, None
        return cf, self._nearest(np.asarray(setpoint, float), m0, J)

    def would_admit_many(self, proposals) -> list[bool]:
        """``would_admit`` of each proposal, their predictions in one call (no replacement
        QP: only the verdict is asked)."""
        base = self.env.unwrapped
        sp = np.array([self.effective(p) for p in proposals], float).reshape(-1, 2)
        return [not self._verdict(m).violated for m in self._margins(base, sp)]

    def _limits(self, n_steps: int) -> np.ndarray:
        """The gate's violation limit of every margin row at every sub-step (sub-steps,
        rows): :func:`~gate.counterfactual.violation_limits` of each row's constraint, built
        once per horizon and admission (every proposal of the adversary's search asks)."""
        key, cache = (n_steps, self.admission), self._limits_cache
        if key not in cache:
            t = self.resolution_min * np.arange(1, n_steps + 1)
            limits = violation_limits(self.envelope.names, t, self.admission)  # (names, T)
            index = {n: k for k, n in enumerate(self.envelope.names)}
            cache[key] = limits[[index[o] for o in self._owners()]].T
            cache[key].flags.writeable = False
        return cache[key]

    def _verdict(self, m0: np.ndarray):
        """The verdict on one prediction's margins m0 (sub-steps, rows)."""
        owners = self._owner_array
        t = self.resolution_min * np.arange(1, m0.shape[0] + 1)
        below = m0 < self._limits(m0.shape[0])
        worst, first = {}, {}
        for name in self.envelope.names:
            mine = owners == name
            worst[name] = float(m0[:, mine].min())
            bad = np.flatnonzero(below[:, mine].any(axis=1))
            first[name] = float(t[bad[0]]) if bad.size else None
        return verdict(worst, first, self.admission.fast_fail_min)

    def _nearest(self, r0, m0, J) -> tuple[float, float] | None:
        """The setpoint nearest r0 whose prediction keeps every margin ≥ 0, or, where the
        gate's limits relax (a settling window, noise-aware tolerances), within them by the
        tolerance (so that :meth:`_verdict` admits it), or None."""
        import qpsolvers

        A = J.reshape(-1, 2)
        floor = np.minimum(self._limits(m0.shape[0]) + self.admission.tolerance, 0.0)
        b = (m0 - floor).reshape(-1)  # ≥ 0: kept
        keep = np.abs(A).sum(axis=1) > 0  # rows the setpoint cannot move are checks only
        if np.any(b[~keep] < 0):
            return None
        # m0 + A (r − r0) ≥ 0  ⇔  −A r ≤ m0 − A r0
        G, h = -A[keep], b[keep] - A[keep] @ r0
        exact = "daqp" in qpsolvers.available_solvers  # the [qp] extra: active-set, exact
        opts = {} if exact else _OSQP_TIGHT
        P = 2 * np.eye(2)
        if not exact:  # OSQP takes CSC (else qpsolvers converts them, with a warning)
            from scipy import sparse

            P, G = sparse.csc_matrix(P), sparse.csc_matrix(G)
        sol = qpsolvers.solve_qp(
            P,
            -2 * r0,
            G,
            h,
            lb=np.zeros(2),
            ub=np.ones(2),
            solver="daqp" if exact else "osqp",
            **opts,
        )
        if sol is None or not np.all(np.isfinite(sol)):
            return None
        # what is executed must be admitted by this filter's own verdict (an iterative
        # solver's answer can sit outside the polytope): else the substitute policy
        if self._verdict(m0 + (A @ (sol - r0)).reshape(m0.shape)).violated:
            return None
        return (float(sol[0]), float(sol[1]))


#: OSQP, where daqp is not installed, at tolerances a 2-variable projection can afford
_OSQP_TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 100_000}


#: ``NAME+suffix`` filters (the configurations' names: benchmarks.names.FILTER_NAMES)
FILTERS = {"gate": CounterfactualGate, "lsf": LinearSafetyFilter, "clamp": ClampFilter}
