"""Generated C with the batch as the inner loop: a CasADi SX function, N columns at a time.

CasADi's own code generator emits scalar code, one column per call. For a batch of columns
that all run the same regulatory tick, :func:`emit_batched_c` walks the SX function's
instruction list (``Function.instruction_id`` / ``_input`` / ``_output`` / ``_constant``) and
writes each instruction once as an operation on a GCC vector of ``LANES`` doubles, so one
pass advances ``LANES`` columns (AVX-512 where the CPU has it: the code is compiled on the
machine that runs it with ``-march=native``, and cached per CPU target). The operations and
their order are CasADi's, and contraction into fused multiply-adds is switched off, so every
lane computes bit for bit what CasADi's own scalar code computes for that column, whatever
the batch: the single env (a batch of one) and every vector row run the same numbers
(``tests/test_lockstep.py``).

:func:`compile_shared` builds the shared library once per source text and caches it under
``$COLUMNA_CACHE_DIR`` (default ``~/.cache/columna-gym``), as numba caches its kernels, beside
a manifest with its checksum (a truncated or corrupt library is rebuilt).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from ..errors import ColumnaError
from ..simulator import cache_dir, read_manifest, write_manifest

__all__ = ["LANES", "KernelBuildError", "cache_dir", "compile_shared", "emit_batched_c"]

#: Columns per vector operation (4 doubles = one AVX2 register). Measured on AVX-512 too:
#: 4 lanes leave more chunks to spread over threads and beat 8 (and 16, which spills L1).
LANES = 4
_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-shared", "-fPIC")


class KernelBuildError(ColumnaError):
    """The batched kernel could not be generated or compiled (no C compiler, or an SX
    operation the emitter does not know)."""


def _binary(op: str):
    return lambda a, b: f"{a} {op} {b}"


# Comparisons and logic yield 1.0 / 0.0 as CasADi's do: a lane mask AND the bits of 1.0.
_ONE = "ONE"
_OPS = {
    ca.OP_ADD: _binary("+"),
    ca.OP_SUB: _binary("-"),
    ca.OP_MUL: _binary("*"),
    ca.OP_DIV: _binary("/"),
    ca.OP_NEG: lambda a: f"-{a}",
    ca.OP_INV: lambda a: f"1.0 / {a}",
    ca.OP_TWICE: lambda a: f"{a} + {a}",
    ca.OP_SQ: lambda a: f"{a} * {a}",
    ca.OP_FABS: lambda a: f"(vd)((vi){a} & ABSMASK)",
    ca.OP_LT: lambda a, b: f"(vd)(({a} < {b}) & {_ONE})",
    ca.OP_LE: lambda a, b: f"(vd)(({a} <= {b}) & {_ONE})",
    ca.OP_EQ: lambda a, b: f"(vd)(({a} == {b}) & {_ONE})",
    ca.OP_NE: lambda a, b: f"(vd)(({a} != {b}) & {_ONE})",
    ca.OP_NOT: lambda a: f"(vd)(({a} == 0.0) & {_ONE})",
    ca.OP_AND: lambda a, b: f"(vd)((({a} != 0.0) & ({b} != 0.0)) & {_ONE})",
    ca.OP_OR: lambda a, b: f"(vd)((({a} != 0.0) | ({b} != 0.0)) & {_ONE})",
    ca.OP_IF_ELSE_ZERO: lambda c, x: f"(vd)(({c} != 0.0) & (vi){x})",
    # fmin/fmax with C99's NaN rule (a NaN operand yields the other one)
    ca.OP_FMIN: lambda a, b: f"vmin({a}, {b})",
    ca.OP_FMAX: lambda a, b: f"vmax({a}, {b})",
}

_PRELUDE = f"""\
#include <string.h>
typedef double vd __attribute__((vector_size({8 * LANES})));
typedef long long vi __attribute__((vector_size({8 * LANES})));
#define L {LANES}
static const vi ONE = {{{", ".join(["0x3FF0000000000000LL"] * LANES)}}};
static const vi ABSMASK = {{{", ".join(["0x7FFFFFFFFFFFFFFFLL"] * LANES)}}};
static inline vd vsel(vi m, vd a, vd b) {{ return (vd)((m & (vi)a) | (~m & (vi)b)); }}
static inline vd vmin(vd a, vd b) {{ return vsel((a < b) | (b != b), a, b); }}
static inline vd vmax(vd a, vd b) {{ return vsel((a > b) | (b != b), a, b); }}
"""


def _kernel(f: ca.Function, name: str) -> str:
    """One SX function as ``static void name(const vd** in, vd** out)`` over ``LANES`` lanes."""
    if not f.is_a("SXFunction"):
        raise KernelBuildError(f"{f.name()} is not an SX function")
    for i in range(f.n_in()):
        if not f.sparsity_in(i).is_dense():
            raise KernelBuildError(f"input {i} of {f.name()} is not dense")
    lines = [f"static void {name}(const vd* const* in, vd* const* out) {{"]
    lines.append(f"  vd w[{max(f.sz_w(), 1)}];")
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        ins, outs = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"  w[{outs[0]}] = in[{ins[0]}][{ins[1]}];")
        elif op == ca.OP_OUTPUT:
            lines.append(f"  out[{outs[0]}][{outs[1]}] = w[{ins[0]}];")
        elif op == ca.OP_CONST:
            c = float.hex(f.instruction_constant(k))  # exact, sign of zero included
            lines.append(f"  w[{outs[0]}] = (vd){{{', '.join([c] * LANES)}}};")
        elif op in _OPS:
            args = [f"w[{i}]" for i in ins[: 1 if op in _UNARY else 2]]
            lines.append(f"  w[{outs[0]}] = {_OPS[op](*args)};")
        else:
            names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
            raise KernelBuildError(
                f"{f.name()}: SX operation {names.get(op, op)} has no batched form"
            )
    lines.append("}")
    return "\n".join(lines)


_UNARY = {ca.OP_NEG, ca.OP_INV, ca.OP_TWICE, ca.OP_SQ, ca.OP_FABS, ca.OP_NOT}


def emit_batched_c(functions: dict[str, ca.Function]) -> str:
    """C source defining ``static void <name>(const vd* const* in, vd* const* out)`` for
    each SX function, every value a vector of ``LANES`` columns."""
    return _PRELUDE + "\n\n".join(_kernel(f, name) for name, f in functions.items())


def _compiler() -> str:
    for cc in ("gcc", "cc"):
        if shutil.which(cc):
            return cc
    raise KernelBuildError(
        "the batched env needs a C compiler (gcc) on PATH to build its kernel; "
        "install one (Debian: apt install gcc) or use the single env ColumnA-v1"
    )


@functools.cache
def native_target(cc: str) -> str:
    """What ``-march=native`` means to ``cc`` on this CPU (its version, the target and every
    feature flag, from ``-###``), so a cache shared between machines (an NFS home) never hands
    one CPU a library built with another's instructions."""
    r = subprocess.run(
        [cc, "-march=native", "-###", "-E", "-x", "c", os.devnull],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        raise KernelBuildError(f"{cc} cannot resolve -march=native:\n{r.stderr[-2000:]}")
    return r.stderr


def compile_shared(source: str) -> ctypes.CDLL:
    """Compile ``source`` into a shared library (cached by the hash of source, flags, compiler
    and CPU target)."""
    from filelock import FileLock

    cc = _compiler()
    ident = "\0".join((source, cc, *_FLAGS, native_target(cc)))
    key = hashlib.sha256(ident.encode()).hexdigest()[:20]
    d = cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    lib, manifest = d / f"batched_{key}.so", d / f"batched_{key}.json"
    with FileLock(str(lib) + ".lock"):
        if read_manifest(manifest) is None:
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                src = Path(tmp) / "kernel.c"
                src.write_text(source)
                out = Path(tmp) / "kernel.so"
                r = subprocess.run(
                    [cc, *_FLAGS, str(src), "-o", str(out), "-lm"],
                    capture_output=True,
                    text=True,
                )
                if r.returncode != 0:
                    raise KernelBuildError(
                        f"{cc} failed on the batched kernel:\n{r.stderr[-2000:]}"
                    )
                os.replace(out, lib)  # atomic: a reader never sees half a library
                write_manifest(manifest, lib)
    return ctypes.CDLL(str(lib))
