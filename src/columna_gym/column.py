"""``ColumnA``: the public face of the plant (model, simulator, steady states, linearization)."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from functools import cache, lru_cache
from importlib import resources

import numpy as np

from .errors import InvalidInputError, NonPhysicalStateError
from .linear import Linearization, linearize
from .model import ColumnAModel
from .params import NOMINAL_INPUTS, ColumnAParameters, LevelLoops
from .simulator import IntegratorSettings, Simulator
from .spec import SPEC
from .steady_state import PreStage, SteadyStateSettings, solve_lv_steady_state, solve_pre_stage
from .validation import (
    check_flow,
    check_fraction,
    check_state,
    check_time_grid,
    state_problem,
    unphysical_rows,
)

__all__ = ["ColumnA", "get_model"]

InputLike = float | Sequence[float] | np.ndarray | Callable[[float], float]


@cache
def get_model(params: ColumnAParameters, level: LevelLoops) -> ColumnAModel:
    """One symbolic model per parameter set per process (kept: compiled code is cached per
    model)."""
    return ColumnAModel(params=params, level=level)


@lru_cache(maxsize=1)
def _reference_state() -> np.ndarray:
    text = (
        resources.files("columna_gym.data")
        .joinpath("skogestad_column_a_steady_state.json")
        .read_text()
    )
    ss = json.loads(text)["steady_state"]
    return np.r_[ss["compositions"], ss["holdups_kmol"]].astype(float)


def _check_trajectory(X: np.ndarray, t: np.ndarray) -> None:
    bad = unphysical_rows(X)
    if bad.any():
        k = int(np.argmax(bad))
        raise NonPhysicalStateError(
            f"{state_problem(X[k])} at t = {t[k]:g} min", t=t[max(k - 1, 0)], state=X[max(k - 1, 0)]
        )


class ColumnA:
    """Skogestad's Column A in the LV configuration (P level loops on D and B).

    41 stages, 82 states (compositions reboiler→condenser, then holdups in kmol). The inputs
    LT, VB, F are in kmol/min, zF is a mole fraction, qF the feed liquid fraction.

    Args:
        params: physical constants (default: Column A).
        level: the P level loops (default: Kc = 10 on both, setpoints 0.5 kmol).
        integrator: tolerances and JIT of the compiled integrator.
        steady: settings of the steady-state solvers.
        own_model: build a model for this column alone instead of the process's shared one
            (:func:`get_model`, kept for good): a plant drawn per episode is freed with its
            column.
    """

    def __init__(
        self,
        *,
        params: ColumnAParameters | None = None,
        level: LevelLoops | None = None,
        integrator: IntegratorSettings | None = None,
        steady: SteadyStateSettings | None = None,
        own_model: bool = False,
    ) -> None:
        self.params = params or ColumnAParameters()
        self.level = level or LevelLoops()
        self.model = (
            ColumnAModel(params=self.params, level=self.level)
            if own_model
            else get_model(self.params, self.level)
        )
        self.simulator = Simulator(self.model, settings=integrator)
        self.steady_settings = steady or SteadyStateSettings()

    @property
    def n_states(self) -> int:
        return self.model.n_states

    def nominal_state(self) -> np.ndarray:
        """Skogestad's ``cola_init`` steady state (LT = 2.70629, VB = 3.20629, F = 1, zF = 0.5)."""
        return _reference_state().copy()

    def rhs(
        self, x, *, LT: float, VB: float, F: float = 1.0, zF: float = 0.5, qF: float = 1.0
    ) -> np.ndarray:
        """dX/dt of the LV-closed plant."""
        x = check_state(x, "x")
        P = self._inputs(LT=LT, VB=VB, F=F, zF=zF, qF=qF)
        return np.asarray(self.model.f_lv(x, P)).ravel()

    def simulate(
        self,
        x0,
        t_eval,
        LT: InputLike = NOMINAL_INPUTS["LT"],
        VB: InputLike = NOMINAL_INPUTS["VB"],
        F: InputLike = 1.0,
        zF: InputLike = 0.5,
        qF: InputLike = 1.0,
        *,
        check_physics: bool = True,
    ) -> np.ndarray:
        """Integrate the LV-closed plant; returns the states at ``t_eval``, shape (len, 82).

        Each input is a constant, an array with one value per interval of ``t_eval``
        (piecewise constant) or a callable of t sampled at each interval's start.
        """
        x0 = check_state(x0, "x0", n_states=self.n_states)
        t = check_time_grid(t_eval)
        cols = [
            self._series(v, name, t)
            for name, v in (("LT", LT), ("VB", VB), ("F", F), ("zF", zF), ("qF", qF))
        ]
        for name, col in zip(("LT", "VB", "F"), cols[:3], strict=True):
            check_flow(col, name)
        check_fraction(cols[3], "zF")
        check_fraction(cols[4], "qF")
        X = self.simulator.integrate(x0, t, np.column_stack(cols))
        if check_physics:
            _check_trajectory(X, t)
        return X

    def steady_state(
        self,
        *,
        F: float = 1.0,
        zF: float = 0.5,
        qF: float = 1.0,
        LT: float = NOMINAL_INPUTS["LT"],
        VB: float = NOMINAL_INPUTS["VB"],
        x0=None,
    ) -> np.ndarray:
        """LV-closed steady state at the given inputs, warm-started at ``x0`` (default nominal)."""
        P = self._inputs(LT=LT, VB=VB, F=F, zF=zF, qF=qF)
        guess = self.nominal_state() if x0 is None else check_state(x0, "x0")
        x, _ = solve_lv_steady_state(
            self.model, self.simulator, P, guess, settings=self.steady_settings
        )
        return x

    def pre_stage(
        self,
        *,
        F: float,
        zF: float,
        qF: float = 1.0,
        target: tuple[float, float] = SPEC,
        x0=None,
        mv0: tuple[float, float] | None = None,
    ) -> PreStage:
        """(LT*, VB*) and the steady state that put the column on ``target`` (y_D, x_B).

        The default warm start is the nominal on-spec profile with the MVs scaled by F.
        """
        self._inputs(LT=0.0, VB=0.0, F=F, zF=zF, qF=qF)
        p = self.params
        guess = self.nominal_state() if x0 is None else check_state(x0, "x0")
        mv = mv0 if mv0 is not None else (p.L0 * F / p.F0, p.V0 * F / p.F0)
        return solve_pre_stage(
            self.model,
            self.simulator,
            F=F,
            zF=zF,
            qF=qF,
            x_guess=guess,
            mv_guess=mv,
            target=target,
            settings=self.steady_settings,
        )

    def linearize(
        self, xs, *, LT: float, VB: float, F: float = 1.0, zF: float = 0.5, qF: float = 1.0
    ) -> Linearization:
        """A, B (LT, VB), Bd (F, zF), C (y_D, x_B) of the LV-closed plant at ``xs``."""
        xs = check_state(xs, "xs")
        return linearize(self.model, xs, self._inputs(LT=LT, VB=VB, F=F, zF=zF, qF=qF))

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _inputs(*, LT, VB, F, zF, qF) -> np.ndarray:
        for name, v in (("LT", LT), ("VB", VB), ("F", F)):
            check_flow(float(v) if np.ndim(v) == 0 else v, name)
        check_fraction(zF, "zF")
        check_fraction(qF, "qF")
        return np.array([LT, VB, F, zF, qF], dtype=float)

    @staticmethod
    def _series(value: InputLike, name: str, t: np.ndarray) -> np.ndarray:
        n = len(t) - 1
        if callable(value):
            return np.array([float(value(tk)) for tk in t[:-1]])
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            return np.full(n, float(arr))
        if arr.shape != (n,):
            raise InvalidInputError(
                name, f"a series needs one value per interval ({n}), got shape {arr.shape}"
            )
        return arr
