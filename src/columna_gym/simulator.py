"""The compiled integrator for the LV-closed plant (CasADi CVODES, JIT where a compiler exists).

Integrators are built once per process and reused. The ODE is time-scaled (τ = (t − t0)/T,
dX/dτ = T·f) so that one integrator serves every time grid of the same *shape*: all uniform
grids with n points share one, whatever their span or start. Inputs are piecewise constant
over the grid's intervals (CasADi's ``u`` input), so constant and time-varying inputs use the
same compiled object.

A JIT integrator is compiled once per machine: its library and the serialized integrator are
cached under :func:`cache_dir` by the hash of the right-hand side's generated C, the grid and
the options (:func:`cached_integrator`), so a fresh process loads it in milliseconds.

Default tolerances are rtol 1e-8, atol 1e-10 (SPEC §1.7, transients). Against a run at
rtol 1e-12 the 500-min open-loop step responses then agree to ≈ 1e-8 in y_D and x_B, two
orders inside the 1e-6 required against Skogestad's MATLAB code.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np

from .errors import IntegrationError
from .files import atomic_write
from .model import ColumnAModel

__all__ = [
    "IntegratorSettings",
    "Simulator",
    "cache_dir",
    "cached_integrator",
    "jit_available",
    "jit_options",
    "read_manifest",
    "sundials_reason",
    "write_manifest",
]


@dataclass(frozen=True, kw_only=True)
class IntegratorSettings:
    """Settings of the compiled integrator.

    Attributes:
        rtol, atol: CVODES relative and absolute tolerances.
        max_num_steps: CVODES step cap per output interval.
        jit: ``"auto"`` compiles the right-hand side and Jacobian with the system C compiler
            when one exists (≈ 0.7 s per integrator once per machine, then loaded from the
            cache in ≈ 10 ms; ≈ 1.6× faster calls);
            ``True`` requires it; ``False`` uses CasADi's virtual machine.
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    max_num_steps: int = 100_000
    jit: bool | Literal["auto"] = "auto"


def jit_available() -> bool:
    """True when a C compiler for CasADi's JIT is on PATH."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


#: integrators per model, then (settings, grid): weakly keyed, so a model drawn per episode
#: goes with its column (the integrators hold no reference to it)
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_JIT_FLAGS = ("-O2",)
#: the JIT's source-file prefix: CasADi's integrators also write a copy of the generated source
#: into the working directory, which :func:`cached_integrator` removes (this process's only)
_JIT_NAME = f"columna_jit_{os.getpid()}_"


def cache_dir() -> Path:
    """Where compiled code is cached: ``$COLUMNA_CACHE_DIR``, default ``~/.cache/columna-gym``."""
    root = os.environ.get("COLUMNA_CACHE_DIR") or Path.home() / ".cache" / "columna-gym"
    return Path(root)


def jit_options() -> dict:
    """CasADi shell-compiler options: -O2, the libraries kept in :func:`cache_dir` (each under
    a name of its own, so a library another process has loaded is never overwritten)."""
    return {
        "flags": list(_JIT_FLAGS),
        "verbose": False,
        "directory": str(cache_dir()) + os.sep,
        "cleanup": False,
    }


def read_manifest(manifest: Path) -> dict | None:
    """A cache entry: the JSON ``manifest`` naming a library beside it and its SHA-256; None
    where either is missing or unreadable or the library's bytes no longer match (truncated,
    corrupt): the caller rebuilds."""
    try:
        entry = json.loads(manifest.read_text())
        lib = manifest.with_name(entry["library"])
        digest = hashlib.sha256(lib.read_bytes()).hexdigest()
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return entry if digest == entry.get("sha256") else None


def write_manifest(manifest: Path, library: Path, **extra) -> None:
    """Publish ``library`` (already complete, in the manifest's folder) under ``manifest``:
    written to a temporary name and renamed, so a reader sees the old entry or the new one."""
    entry = {"library": library.name, "sha256": hashlib.sha256(library.read_bytes()).hexdigest()}
    atomic_write(manifest, json.dumps({**entry, **extra}))


def cached_integrator(name: str, dae: dict, grid: list[float], opts: dict) -> ca.Function:
    """``ca.integrator(name, "cvodes", dae, 0, grid, opts)`` JIT-compiled once per machine.

    Keyed by the SHA-256 of the right-hand side's generated C (deterministic names), the grid,
    the options, CasADi's version and the compiler; built and published under a per-key file
    lock, so concurrent processes build once and all load the same valid library. An entry
    whose library fails its checksum, or that this CasADi cannot load, is rebuilt.
    """
    from filelock import FileLock

    rhs = ca.Function("dae", [dae["x"], dae["p"], dae["u"]], [dae["ode"]])
    gen = ca.CodeGenerator("dae")
    gen.add(rhs)
    ident = [gen.dump(), name, grid, opts, ca.__version__, _compiler(), _JIT_FLAGS]
    key = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:20]
    d = cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    stem = f"integrator_{key}"
    manifest = d / f"{stem}.json"
    with FileLock(str(d / f"{stem}.lock")):
        entry = read_manifest(manifest)
        if entry is not None:
            try:
                return ca.Function.deserialize(entry["function"])
            except (RuntimeError, KeyError, TypeError):  # e.g. the library moved: rebuild
                pass
        before = set(d.glob(f"{stem}*.so"))
        jit = {**jit_options(), "name": stem}
        jit_opts = {"jit": True, "compiler": "shell", "jit_options": jit, "jit_name": _JIT_NAME}
        try:  # "link": the serialized integrator names its library, which stays in the cache
            fun = ca.integrator(
                name, "cvodes", dae, 0.0, grid, {**opts, **jit_opts, "jit_serialize": "link"}
            )
        finally:  # the integrator's copy of its source in the working directory, the objects
            for stray in (*Path.cwd().glob(f"{_JIT_NAME}*.c"), *d.glob(f"{stem}*.o")):
                stray.unlink(missing_ok=True)
        new = sorted(set(d.glob(f"{stem}*.so")) - before)
        if len(new) != 1:
            raise RuntimeError(f"CasADi's JIT left {len(new)} libraries {stem}*.so in {d}")
        write_manifest(manifest, new[0], function=fun.serialize())
        for old in before:  # replaced (a process that loaded one keeps its mapping)
            old.unlink(missing_ok=True)
    return fun


def _compiler() -> str:
    return shutil.which("gcc") or shutil.which("cc") or ""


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
    def _options(self) -> dict:
        s = self.settings
        return {
            "reltol": s.rtol,
            "abstol": s.atol,
            "max_num_steps": s.max_num_steps,
            "error_on_fail": True,
            "show_eval_warnings": False,
            # SUNDIALS prints its own warnings to stdout; failures surface as IntegrationError.
            "disable_internal_warnings": True,
        }

    def _integrator(self, grid: tuple[float, ...]) -> ca.Function:
        mine = _CACHE.setdefault(self.model, {})
        fun = mine.get((self.settings, grid))
        if fun is None:
            fun = mine[(self.settings, grid)] = self._build(list(grid))
        return fun

    def _build(self, grid: list[float]) -> ca.Function:
        if self._use_jit:
            try:
                return cached_integrator("column_a", self._dae, grid, self._options())
            except (RuntimeError, OSError) as exc:  # no usable compiler or cache: say so, go on
                if self.settings.jit is True:
                    raise
                warnings.warn(f"CasADi JIT failed ({exc}); using the interpreter", stacklevel=4)
                self._use_jit = False
        return ca.integrator("column_a", "cvodes", self._dae, 0.0, grid, self._options())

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
