"""The regulatory ticks of N ≥ 1 columns in one compiled call: what every env steps on.

The tick is the one of :mod:`.closed_loop` (the same SX function, built once from the plant
model); :mod:`.simd` turns it into C that advances ``LANES`` columns per vector operation, and
a small driver loops the ticks of a block, writes every column's trajectory rows and the RK4
stability certificate at the first tick of each group of ten. The batch is split over threads
(ctypes releases the GIL for the call). A column whose certificate fails, or whose state turns
non-finite, is redone alone with CVODES (``TickBlock.cvodes``). The single env is a batch of
one through the same kernel, so a row of the vector env is the single env by construction; the
kernel is compiled once per machine (cached on disk by its source hash).

:func:`run_ticks` is the entry point: it sends the rows with the nominal plant and the loops on
the truth through the default tick and the others (a drawn plant, loops on the analyzers)
through the general tick (``G_FIELDS`` appended to the parameters).
"""

from __future__ import annotations

import ctypes
import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ColumnaError
from ..model import ColumnAModel
from .closed_loop import (
    G_FIELDS,
    N_CONTROLLER,
    P_FIELDS,
    RK4_SAFE_RADIUS,
    TRAJ_FIELDS,
    TickSettings,
    build_tick,
    tick_block,
)
from .simd import LANES, compile_shared, emit_batched_c

__all__ = ["BatchTickBlock", "BlockResult", "batch_tick_block", "extremes", "run_ticks"]

_NT = len(TRAJ_FIELDS)

_DRIVER = """
void columna_block(int n_cols, int n_ticks, int group, int c0, int c1,
                   const double* X, const double* Z, const double* P,
                   double* XE, double* ZE, double* TRAJ, double* CERT,
                   double* FMIN, double* FMAX) {{
  vd xs[2][{nx}], zs[2][{nz}], p[{np}], tr[{nt}], bd[1];  /* the state: now, next */
  vd lo[{nt}], hi[{nt}], nan[{nt}], cert;
  for (int c = c0; c < c1; ++c) {{
    int col[L];
    for (int l = 0; l < L; ++l) {{  /* pad the last chunk with its last column */
      int j = c * L + l;
      col[l] = j < n_cols ? j : n_cols - 1;
    }}
    int now = 0;
    for (int l = 0; l < L; ++l) {{
      for (int i = 0; i < {nx}; ++i) xs[0][i][l] = X[col[l] * {nx} + i];
      for (int i = 0; i < {nz}; ++i) zs[0][i][l] = Z[col[l] * {nz} + i];
      for (int i = 0; i < {np}; ++i) p[i][l] = P[col[l] * {np} + i];
    }}
    for (int f = 0; f < {nt}; ++f) {{
      lo[f] = (vd){{}} + __builtin_inf(); hi[f] = (vd){{}} - __builtin_inf(); nan[f] = (vd){{}};
    }}
    cert = (vd){{}} - __builtin_inf();
    const vd* in[3] = {{0, 0, p}};  /* the states' entries are set at each tick */
    vd* out[4] = {{0, 0, tr, bd}};
    for (int k = 0; k < n_ticks; ++k) {{
      in[0] = xs[now]; in[1] = zs[now]; out[0] = xs[1 - now]; out[1] = zs[1 - now];
      int first = (k % group) == 0;
      if (first) {{  /* the largest certificate; a NaN one stays (as numpy's max) */
        tick_bound(in, out);
        cert = vsel((bd[0] > cert) | (bd[0] != bd[0]), bd[0], cert);
      }} else tick(in, out);
      for (int f = 0; f < {nt}; ++f) {{  /* per-field extremes; a NaN or inf marks nan */
        lo[f] = vmin(tr[f], lo[f]); hi[f] = vmax(tr[f], hi[f]); nan[f] += tr[f] * 0.0;
      }}
      for (int l = 0; l < L; ++l) {{
        if (c * L + l >= n_cols) break;
        double* row = TRAJ + (long)col[l] * {nt} * n_ticks + k;
        for (int f = 0; f < {nt}; ++f) row[(long)f * n_ticks] = tr[f][l];
      }}
      now = 1 - now;  /* the next state is now's: no copy */
    }}
    for (int l = 0; l < L; ++l) {{
      if (c * L + l >= n_cols) break;
      for (int i = 0; i < {nx}; ++i) XE[col[l] * {nx} + i] = xs[now][i][l];
      for (int i = 0; i < {nz}; ++i) ZE[col[l] * {nz} + i] = zs[now][i][l];
      CERT[col[l]] = cert[l];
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


@dataclass(frozen=True, kw_only=True, eq=False)
class BlockResult:
    """N columns after a block of ticks.

    Attributes:
        x: plant states at the end (N, 82); z: controller states (N, 8).
        traj: tick rows (N, len(TRAJ_FIELDS), n_ticks).
        errors: per row, the ``IntegrationError`` / ``NonPhysicalStateError`` of a row the
            CVODES fall-back could not complete either (its outputs are NaN), else None.
        lo, hi: each row's per-field minimum and maximum over the ticks (N, len(TRAJ_FIELDS));
            NaN for a field that was not finite: what the margins and trip checks read.
        redone: rows redone with CVODES (N,) bool.
        certificate: each row's largest RK4 stability bound over the block (NaN where the
            kernel did not run); above ``RK4_SAFE_RADIUS`` the row was redone.
    """

    x: np.ndarray
    z: np.ndarray
    traj: np.ndarray
    errors: list
    lo: np.ndarray
    hi: np.ndarray
    redone: np.ndarray
    certificate: np.ndarray


def extremes(traj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-field minimum and maximum over the last axis, NaN where a sample is not finite
    (the kernel's convention): (…, fields) each."""
    with np.errstate(invalid="ignore"):
        finite = np.all(np.isfinite(traj), axis=-1)
        return (
            np.where(finite, traj.min(axis=-1), np.nan),
            np.where(finite, traj.max(axis=-1), np.nan),
        )


class BatchTickBlock:
    """``block(X, Z, P, n_ticks)`` advances N columns ``n_ticks`` ticks each.

    X (N, 82), Z (N, 8), P (N, len(P_FIELDS) [+ len(G_FIELDS) for the general tick]) are the
    tick's ``x``, ``z``, ``p`` per row; returns a :class:`BlockResult`. ``fallbacks`` counts
    rows redone with CVODES. ``method="cvodes"`` settings redo every row with CVODES.
    """

    def __init__(
        self,
        model: ColumnAModel,
        settings: TickSettings,
        *,
        general: bool = False,
        threads: int | None = None,
    ):
        self.model, self.settings, self.general = model, settings, general
        self.threads = threads or _threads()
        self.fallbacks = 0
        self._fn = self._pool = None
        if settings.method == "rk4":
            self._fn = self._compile(model, settings, general)
            self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    @staticmethod
    def _compile(model: ColumnAModel, settings: TickSettings, general: bool):
        src = emit_batched_c(
            {
                "tick": build_tick(model, settings, general=general),
                "tick_bound": build_tick(model, settings, with_bound=True, general=general),
            }
        )
        n_p = len(P_FIELDS) + (len(G_FIELDS) if general else 0)
        src += _DRIVER.format(nx=model.n_states, nz=N_CONTROLLER, np=n_p, nt=_NT)
        fn = compile_shared(src).columna_block
        fn.argtypes = [ctypes.c_int] * 5 + [ctypes.c_void_p] * 9  # the arrays' addresses
        fn.restype = None
        return fn

    def __call__(self, X: np.ndarray, Z: np.ndarray, P: np.ndarray, n_ticks: int) -> BlockResult:
        X = np.ascontiguousarray(X, dtype=np.float64)
        Z = np.ascontiguousarray(Z, dtype=np.float64)
        P = np.ascontiguousarray(P, dtype=np.float64)
        n = X.shape[0]
        XE, ZE = np.empty_like(X), np.empty_like(Z)
        traj = np.empty((n, _NT, n_ticks))
        lo, hi, cert = np.empty((n, _NT)), np.empty((n, _NT)), np.empty(n)
        if self._fn is None:
            cert[:] = np.nan
            bad = np.ones(n, bool)
        else:
            self._run_kernel(n_ticks, X, Z, P, XE, ZE, traj, cert, lo, hi)
            bad = ~(np.isfinite(XE).all(axis=1) & (cert <= RK4_SAFE_RADIUS))
        errors: list[Exception | None] = [None] * n
        if bad.any():
            single = tick_block(
                self.model, replace(self.settings, method="cvodes"), n_ticks, general=self.general
            )
            for i in np.flatnonzero(bad):
                self.fallbacks += 1
                try:
                    XE[i], ZE[i], traj[i] = single.cvodes(X[i], Z[i], P[i])
                except ColumnaError as exc:
                    errors[i] = exc
                    XE[i], ZE[i], traj[i] = np.nan, np.nan, np.nan
                lo[i], hi[i] = extremes(traj[i])
        return BlockResult(
            x=XE, z=ZE, traj=traj, errors=errors, lo=lo, hi=hi, redone=bad, certificate=cert
        )

    def _run_kernel(self, n_ticks: int, *arrays: np.ndarray) -> None:
        """The compiled ticks over every row of the driver's arrays (X, Z, P, XE, ZE, TRAJ,
        CERT, FMIN, FMAX), the chunks of ``LANES`` rows split over the threads."""
        n = arrays[0].shape[0]
        group = 10 if n_ticks % 10 == 0 else 1
        ptrs = [_address(a) for a in arrays]
        chunks = -(-n // LANES)
        parts = min(self.threads, chunks)
        if self._pool is None or parts == 1:
            self._fn(n, n_ticks, group, 0, chunks, *ptrs)
            return
        edges = [round(i * chunks / parts) for i in range(parts + 1)]
        futs = [
            self._pool.submit(self._fn, n, n_ticks, group, a, b, *ptrs)
            for a, b in itertools.pairwise(edges)
            if b > a
        ]
        for f in futs:
            f.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False)


def _address(a: np.ndarray) -> int:
    """The address of a C-contiguous array's data: through ctypes' buffer view where it is
    writable (a third of ``a.ctypes.data``'s cost, nine arrays a call)."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError, BufferError):  # read-only, empty
        return a.ctypes.data


_BLOCKS: dict[tuple, BatchTickBlock] = {}


def batch_tick_block(
    model: ColumnAModel, settings: TickSettings, *, general: bool = False
) -> BatchTickBlock:
    """The cached block for (model, settings, general); built (or read from the kernel
    cache on disk) once per process."""
    key = (model, settings, general)  # the model itself: an id can be reused
    blk = _BLOCKS.get(key)
    if blk is None:
        blk = _BLOCKS[key] = BatchTickBlock(model, settings, general=general)
    return blk


def run_ticks(
    model: ColumnAModel,
    settings: TickSettings,
    X: np.ndarray,
    Z: np.ndarray,
    P: np.ndarray,
    n_ticks: int,
    *,
    plant: list[np.ndarray | None] | None = None,
) -> BlockResult:
    """``n_ticks`` ticks of N rows: P (N, len(P_FIELDS)); ``plant[i]`` is row i's
    ``G_FIELDS`` (the general tick) or None (the default tick, the paper's path)."""
    n = X.shape[0]
    if plant is None or all(g is None for g in plant):
        return batch_tick_block(model, settings)(X, Z, P, n_ticks)
    general = np.array([g is not None for g in plant])
    G = np.array([plant[i] for i in np.flatnonzero(general)], float)
    gen = batch_tick_block(model, settings, general=True)(
        X[general], Z[general], np.hstack([P[general], G]), n_ticks
    )
    if general.all():
        return gen
    dft = batch_tick_block(model, settings)(X[~general], Z[~general], P[~general], n_ticks)
    parts = dict.fromkeys(("x", "z", "traj", "lo", "hi", "redone", "certificate"))
    for key in parts:
        a, b = getattr(gen, key), getattr(dft, key)
        out = np.empty((n, *a.shape[1:]), dtype=a.dtype)
        out[general], out[~general] = a, b
        parts[key] = out
    errors = [None] * n
    for src, rows in ((gen, np.flatnonzero(general)), (dft, np.flatnonzero(~general))):
        for e, i in zip(src.errors, rows, strict=True):
            errors[i] = e
    return BlockResult(errors=errors, **parts)
