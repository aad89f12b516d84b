"""N columns' regulatory ticks in one compiled call (the batched twin of ``TickBlock``).

The tick is the one of :mod:`.closed_loop` (the same SX function, built once from the plant
model); :mod:`.simd` turns it into C that advances ``LANES`` columns per vector operation, and
a small driver loops the ticks of a block, writes every column's trajectory rows and the RK4
stability certificate at the first tick of each group of ten, exactly as the single block
does. The batch is split over threads (ctypes releases the GIL for the call). A column whose
certificate fails, or whose state turns non-finite, is redone alone with CVODES through the
single ``TickBlock``, so every column's numbers are those the single env would produce.
"""

from __future__ import annotations

import ctypes
import itertools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..errors import ColumnaError
from ..model import ColumnAModel
from .closed_loop import (
    N_CONTROLLER,
    P_FIELDS,
    RK4_SAFE_RADIUS,
    TRAJ_FIELDS,
    TickSettings,
    build_tick,
)
from .closed_loop import tick_block as _single_block
from .simd import LANES, compile_shared, emit_batched_c

__all__ = ["BatchTickBlock", "batch_tick_block"]

_NT = len(TRAJ_FIELDS)

_DRIVER = """
void columna_block(int n_cols, int n_ticks, int group, int c0, int c1,
                   const double* X, const double* Z, const double* P,
                   double* XE, double* ZE, double* TRAJ, double* BOUND,
                   double* FMIN, double* FMAX) {{
  vd x[{nx}], z[{nz}], p[{np}], xn[{nx}], zn[{nz}], tr[{nt}], bd[1];
  vd lo[{nt}], hi[{nt}], nan[{nt}];
  const int n_groups = n_ticks / group;
  for (int c = c0; c < c1; ++c) {{
    int col[L];
    for (int l = 0; l < L; ++l) {{  /* pad the last chunk with its last column */
      int j = c * L + l;
      col[l] = j < n_cols ? j : n_cols - 1;
    }}
    for (int l = 0; l < L; ++l) {{
      for (int i = 0; i < {nx}; ++i) x[i][l] = X[col[l] * {nx} + i];
      for (int i = 0; i < {nz}; ++i) z[i][l] = Z[col[l] * {nz} + i];
      for (int i = 0; i < {np}; ++i) p[i][l] = P[col[l] * {np} + i];
    }}
    for (int f = 0; f < {nt}; ++f) {{
      lo[f] = (vd){{}} + __builtin_inf(); hi[f] = (vd){{}} - __builtin_inf(); nan[f] = (vd){{}};
    }}
    const vd* in[3] = {{x, z, p}};
    vd* out[4] = {{xn, zn, tr, bd}};
    for (int k = 0; k < n_ticks; ++k) {{
      int first = (k % group) == 0;
      if (first) tick_bound(in, out); else tick(in, out);
      for (int f = 0; f < {nt}; ++f) {{  /* per-field extremes; a NaN or inf marks nan */
        lo[f] = vmin(tr[f], lo[f]); hi[f] = vmax(tr[f], hi[f]); nan[f] += tr[f] * 0.0;
      }}
      for (int l = 0; l < L; ++l) {{
        if (c * L + l >= n_cols) break;
        double* row = TRAJ + (long)col[l] * {nt} * n_ticks + k;
        for (int f = 0; f < {nt}; ++f) row[(long)f * n_ticks] = tr[f][l];
        if (first) BOUND[(long)col[l] * n_groups + k / group] = bd[0][l];
      }}
      memcpy(x, xn, sizeof x);
      memcpy(z, zn, sizeof z);
    }}
    for (int l = 0; l < L; ++l) {{
      if (c * L + l >= n_cols) break;
      for (int i = 0; i < {nx}; ++i) XE[col[l] * {nx} + i] = x[i][l];
      for (int i = 0; i < {nz}; ++i) ZE[col[l] * {nz} + i] = z[i][l];
      for (int f = 0; f < {nt}; ++f) {{
        int bad = nan[f][l] != 0.0;
        FMIN[col[l] * {nt} + f] = bad ? __builtin_nan("") : lo[f][l];
        FMAX[col[l] * {nt} + f] = bad ? __builtin_nan("") : hi[f][l];
      }}
    }}
  }}
}}
"""


def _threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class BatchTickBlock:
    """``block(X, Z, P, n_ticks)`` advances N columns ``n_ticks`` ticks each.

    X (N, 82), Z (N, 8), P (N, 21) are the single block's ``x``, ``z``, ``p`` per row.
    Returns (X_end, Z_end, traj (N, len(TRAJ_FIELDS), n_ticks), errors): ``errors[i]`` is
    the ``IntegrationError`` / ``NonPhysicalStateError`` of a row the CVODES fall-back could
    not complete either (that row's outputs are then NaN), else None. ``fallbacks`` counts
    rows redone with CVODES. After a call, ``extremes`` holds each row's per-field minimum
    and maximum over the ticks, (N, len(TRAJ_FIELDS)) each (NaN for a field that was not
    finite): what the envelope's margins and the trip checks need.
    """

    def __init__(self, model: ColumnAModel, settings: TickSettings, *, threads: int | None = None):
        if settings.method != "rk4":
            raise ColumnaError("the batched block runs the compiled RK4 tick (method='rk4')")
        self.model, self.settings = model, settings
        self.threads = threads or _threads()
        self.fallbacks = 0
        nx = model.n_states
        src = emit_batched_c(
            {
                "tick": build_tick(model, settings),
                "tick_bound": build_tick(model, settings, with_bound=True),
            }
        )
        src += _DRIVER.format(nx=nx, nz=N_CONTROLLER, np=len(P_FIELDS), nt=_NT)
        self._lib = compile_shared(src)
        fn = self._lib.columna_block
        dp = ctypes.POINTER(ctypes.c_double)
        fn.argtypes = [ctypes.c_int] * 5 + [dp] * 9
        fn.restype = None
        self._fn = fn
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def __call__(self, X: np.ndarray, Z: np.ndarray, P: np.ndarray, n_ticks: int):
        X = np.ascontiguousarray(X, dtype=np.float64)
        Z = np.ascontiguousarray(Z, dtype=np.float64)
        P = np.ascontiguousarray(P, dtype=np.float64)
        n = X.shape[0]
        group = 10 if n_ticks % 10 == 0 else 1
        XE, ZE = np.empty_like(X), np.empty_like(Z)
        traj = np.empty((n, _NT, n_ticks))
        bound = np.empty((n, n_ticks // group))
        lo, hi = np.empty((n, _NT)), np.empty((n, _NT))
        ptrs = [
            a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            for a in (X, Z, P, XE, ZE, traj, bound, lo, hi)
        ]
        chunks = -(-n // LANES)
        parts = min(self.threads, chunks)
        edges = [round(i * chunks / parts) for i in range(parts + 1)]
        if self._pool is None or parts == 1:
            self._fn(n, n_ticks, group, 0, chunks, *ptrs)
        else:
            futs = [
                self._pool.submit(self._fn, n, n_ticks, group, a, b, *ptrs)
                for a, b in itertools.pairwise(edges)
                if b > a
            ]
            for f in futs:
                f.result()
        bad = ~(np.all(np.isfinite(XE), axis=1) & np.all(bound <= RK4_SAFE_RADIUS, axis=1))
        errors: list[Exception | None] = [None] * n
        self.last_fallback_rows = bad
        if bad.any():
            single = _single_block(self.model, self.settings, n_ticks)
            for i in np.flatnonzero(bad):
                self.fallbacks += 1
                try:
                    XE[i], ZE[i], traj[i] = single.cvodes(X[i], Z[i], P[i])
                except ColumnaError as exc:
                    errors[i] = exc
                    XE[i], ZE[i], traj[i] = np.nan, np.nan, np.nan
                with np.errstate(invalid="ignore"):
                    lo[i], hi[i] = traj[i].min(axis=1), traj[i].max(axis=1)
        self.extremes = (lo, hi)
        return XE, ZE, traj, errors

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False)


_BLOCKS: dict[tuple, BatchTickBlock] = {}


def batch_tick_block(model: ColumnAModel, settings: TickSettings) -> BatchTickBlock:
    """The cached batched block for (model, settings); built (or read from the kernel
    cache) once per process."""
    key = (id(model), settings)
    blk = _BLOCKS.get(key)
    if blk is None:
        blk = _BLOCKS[key] = BatchTickBlock(model, settings)
    return blk
