"""The compiled integrator for the LV-closed plant (CasADi CVODES, JIT where a compiler exists).

Integrators are built once per process and reused. The ODE is time-scaled (τ = (t − t0)/T,
dX/dτ = T·f) so that one integrator serves every time grid of the same *shape*: all uniform
grids with n points share one, whatever their span or start. Inputs are piecewise constant
over the grid's intervals (CasADi's ``u`` input), so constant and time-varying inputs use the
same compiled object.

Default tolerances are rtol 1e-8, atol 1e-10 (SPEC §1.7, transients). Against a run at
rtol 1e-12 the 500-min open-loop step responses then agree to ≈ 1e-8 in y_D and x_B, two
orders inside the 1e-6 required against Skogestad's MATLAB code.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np

from .errors import IntegrationError
from .model import ColumnAModel

__all__ = ["IntegratorSettings", "Simulator", "jit_available", "jit_options", "sundials_reason"]


@dataclass(frozen=True, kw_only=True)
class IntegratorSettings:
    """Settings of the compiled integrator.

    Attributes:
        rtol, atol: CVODES relative and absolute tolerances.
        max_num_steps: CVODES step cap per output interval.
        jit: ``"auto"`` compiles the right-hand side and Jacobian with the system C compiler
            when one exists (≈ 0.6 s per integrator at start-up, ≈ 1.6× faster calls);
            ``True`` requires it; ``False`` uses CasADi's virtual machine.
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    max_num_steps: int = 100_000
    jit: bool | Literal["auto"] = "auto"


def jit_available() -> bool:
    """True when a C compiler for CasADi's JIT is on PATH."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


_CACHE: dict[tuple, ca.Function] = {}
_JIT_DIR: list[str] = []


def jit_options() -> dict:
    """CasADi shell-compiler options: -O2, and a private temporary directory per process for
    the generated sources and libraries (CasADi removes its files at exit)."""
    if not _JIT_DIR:
        _JIT_DIR.append(tempfile.mkdtemp(prefix="columna_jit_"))
    return {"flags": ["-O2"], "verbose": False, "directory": _JIT_DIR[0] + os.sep}


#: the JIT's source-file prefix: CasADi's integrators also write a copy of the generated source
#: into the working directory, which :func:`_jit_integrator` removes (this process's only)
_JIT_NAME = f"columna_jit_{os.getpid()}_"


def sundials_reason(exc: RuntimeError) -> str:
    """The SUNDIALS flag out of CasADi's multi-line error text."""
    m = re.search(r'returned "([A-Z_]+)"', str(exc))
    return m.group(1) if m else str(exc).splitlines()[-1]


def _grid_key(tau: np.ndarray) -> tuple[float, ...]:
    return tuple(np.round(tau[1:], 12).tolist())


class Simulator:
    """Integrates dX/dt = f_lv(X, P) with P = (LT, VB, F, zF, qF) piecewise constant."""

    def __init__(self, model: ColumnAModel, *, settings: IntegratorSettings | None = None) -> None:
        self.model = model
        self.settings = settings or IntegratorSettings()
        if self.settings.jit is True and not jit_available():
            raise RuntimeError("IntegratorSettings(jit=True) needs gcc or cc on PATH")
        self._use_jit = self.settings.jit is True or (
            self.settings.jit == "auto" and jit_available()
        )
        T = ca.SX.sym("T")
        self._dae = {"x": model.X, "p": T, "u": model.P, "ode": T * model.ode_lv}

    # -- integrator cache ------------------------------------------------------------------
    def _options(self, jit: bool) -> dict:
        s = self.settings
        opts = {
            "reltol": s.rtol,
            "abstol": s.atol,
            "max_num_steps": s.max_num_steps,
            "error_on_fail": True,
            "show_eval_warnings": False,
            # SUNDIALS prints its own warnings to stdout; failures surface as IntegrationError.
            "disable_internal_warnings": True,
        }
        if jit:
            opts.update(jit=True, compiler="shell", jit_options=jit_options(), jit_name=_JIT_NAME)
        return opts

    def _integrator(self, grid: tuple[float, ...]) -> ca.Function:
        key = (id(self.model), self.settings, grid)
        fun = _CACHE.get(key)
        if fun is None:
            try:
                fun = ca.integrator(
                    "column_a", "cvodes", self._dae, 0.0, list(grid), self._options(self._use_jit)
                )
            except RuntimeError as exc:  # compiler present but unusable: say so, keep going
                if not self._use_jit or self.settings.jit is True:
                    raise
                warnings.warn(f"CasADi JIT failed ({exc}); using the interpreter", stacklevel=3)
                self._use_jit = False
                fun = ca.integrator(
                    "column_a", "cvodes", self._dae, 0.0, list(grid), self._options(False)
                )
            for stray in Path.cwd().glob(f"{_JIT_NAME}*.c"):  # the integrator's copy
                stray.unlink(missing_ok=True)
            _CACHE[key] = fun
        return fun

    # -- integration -----------------------------------------------------------------------
    def integrate(self, x0: np.ndarray, t_eval: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """States at ``t_eval`` (shape (len(t_eval), 82)); ``inputs`` is (len(t_eval)−1, 5).

        Raises :class:`IntegrationError` with the last good grid time and state on failure.
        """
        t_eval = np.asarray(t_eval, dtype=float)
        span = float(t_eval[-1] - t_eval[0])
        tau = (t_eval - t_eval[0]) / span
        fun = self._integrator(_grid_key(tau))
        try:
            out = fun(x0=x0, p=span, u=inputs.T)
            X = np.asarray(out["xf"]).T
        except RuntimeError:
            X = None
        if X is None or not np.all(np.isfinite(X)):
            return self._stepwise(x0, t_eval, inputs)
        return np.vstack([x0, X])

    def _stepwise(self, x0, t_eval, inputs) -> np.ndarray:
        """Retry interval by interval, so a failure reports where the integration broke down."""
        one = self._integrator((1.0,))
        x = np.asarray(x0, dtype=float)
        rows = [x]
        for k in range(len(t_eval) - 1):
            dt = float(t_eval[k + 1] - t_eval[k])
            try:
                nxt = np.asarray(one(x0=x, p=dt, u=inputs[k])["xf"]).ravel()
            except RuntimeError as exc:
                raise IntegrationError(
                    f"CVODES failed on [{t_eval[k]:g}, {t_eval[k + 1]:g}] min: "
                    f"{sundials_reason(exc)}",
                    t=t_eval[k],
                    state=x,
                ) from None
            if not np.all(np.isfinite(nxt)):
                raise IntegrationError(
                    f"state became non-finite on [{t_eval[k]:g}, {t_eval[k + 1]:g}] min",
                    t=t_eval[k],
                    state=x,
                )
            x = nxt
            rows.append(x)
        return np.vstack(rows)
