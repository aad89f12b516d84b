"""Compiled code is built once per machine: the JIT integrators and the batched kernel are
cached on disk by their source hash, loaded by fresh processes, safe under concurrent
builders, and a corrupt or truncated cached library is detected and rebuilt."""

import os
import subprocess
import sys
import time

from columna_gym.simulator import jit_available, read_manifest


def test_this_machine_compiles():  # the suite's setup needs gcc: no silent skip without it
    assert jit_available(), "no C compiler found: install gcc (README, Set up and run)"


# One JIT integrator on a grid no other test uses; prints the end state's bytes. With a
# barrier directory it first says it is ready and waits for "go" (processes that overlap).
_SIMULATE = """
import os, pathlib, sys, time
import numpy as np
from columna_gym import ColumnA
col = ColumnA()
if len(sys.argv) > 1:
    barrier = pathlib.Path(sys.argv[1])
    (barrier / f"ready{os.getpid()}").touch()
    while not (barrier / "go").exists():
        time.sleep(0.01)
X = col.simulate(col.nominal_state(), np.linspace(0.0, 9.1, 3), F=1.1)
assert col.simulator._use_jit
print(X[-1].tobytes().hex())
"""


def _run(cache, cwd, *barrier) -> subprocess.Popen:
    env = {**os.environ, "COLUMNA_CACHE_DIR": str(cache)}
    return subprocess.Popen(
        [sys.executable, "-c", _SIMULATE, *map(str, barrier)],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )


def _simulate(cache, cwd) -> str:
    p = _run(cache, cwd)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0
    return out.strip()


def _files(cache) -> dict:
    """The integrator entries: name -> (inode, mtime) of each manifest and library."""
    return {
        p.name: (p.stat().st_ino, p.stat().st_mtime_ns)
        for p in cache.glob("integrator_*")
        if p.suffix in (".json", ".so")
    }


def test_a_fresh_process_loads_the_integrator_from_the_cache(tmp_path):
    cache = tmp_path / "cache"
    first = _simulate(cache, tmp_path)
    built = _files(cache)
    assert sorted(p.rsplit(".", 1)[1] for p in built) == ["json", "so"]
    (manifest,) = cache.glob("integrator_*.json")
    assert read_manifest(manifest) is not None
    assert _simulate(cache, tmp_path) == first  # the same numbers, bit for bit
    assert _files(cache) == built  # loaded: nothing rebuilt or rewritten
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]  # no source in the cwd


def test_two_processes_compiling_at_once_both_load_a_valid_library(tmp_path):
    cache, barrier = tmp_path / "cache", tmp_path / "barrier"
    barrier.mkdir()
    procs = [_run(cache, tmp_path, barrier) for _ in range(2)]
    for _ in range(30_000):  # both imported and waiting: they start compiling together
        if len(list(barrier.glob("ready*"))) == 2 or any(p.poll() is not None for p in procs):
            break
        time.sleep(0.01)
    (barrier / "go").touch()
    outs = [p.communicate(timeout=300)[0].strip() for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    assert outs[0] == outs[1]
    (manifest,) = cache.glob("integrator_*.json")
    assert len(list(cache.glob("integrator_*.so"))) == 1  # built once, under the lock
    assert read_manifest(manifest) is not None


def test_a_corrupt_integrator_entry_is_detected_and_rebuilt(tmp_path, monkeypatch):
    import numpy as np

    from columna_gym import ColumnA
    from columna_gym.simulator import Simulator, cached_integrator

    monkeypatch.setenv("COLUMNA_CACHE_DIR", str(tmp_path))
    col = ColumnA()
    sim = Simulator(col.model)
    x0, u = col.nominal_state(), np.tile([2.7, 3.2, 1.1, 0.5, 1.0], (2, 1)).T

    def end_state() -> bytes:
        f = cached_integrator("column_a", sim._dae, [0.5, 1.0], sim._options())
        return np.asarray(f(x0=x0, p=9.1, u=u)["xf"])[:, -1].tobytes()

    first = end_state()
    (lib,) = tmp_path.glob("integrator_*.so")
    (manifest,) = tmp_path.glob("integrator_*.json")
    # half the library under its name (renamed in: this process has the old one mapped)
    cut = tmp_path / "cut.so"
    cut.write_bytes(lib.read_bytes()[: lib.stat().st_size // 2])
    os.replace(cut, lib)
    assert read_manifest(manifest) is None  # the checksum no longer matches
    assert end_state() == first
    (rebuilt,) = tmp_path.glob("integrator_*.so")
    assert rebuilt != lib and not lib.exists()  # a new library; the corrupt one removed
    assert read_manifest(manifest)["library"] == rebuilt.name
    manifest.write_text(manifest.read_text()[:100])  # a manifest cut mid-way: not JSON
    assert read_manifest(manifest) is None
    assert end_state() == first
    assert read_manifest(manifest) is not None


def test_a_corrupt_kernel_library_is_detected_and_rebuilt(tmp_path, monkeypatch):
    from columna_gym.regulatory.simd import compile_shared

    monkeypatch.setenv("COLUMNA_CACHE_DIR", str(tmp_path))
    source = "int columna_answer(void) { return 42; }\n"
    assert compile_shared(source).columna_answer() == 42
    (lib,) = tmp_path.glob("batched_*.so")
    inode = lib.stat().st_ino
    assert compile_shared(source).columna_answer() == 42
    assert lib.stat().st_ino == inode  # the second call loaded it
    # a library of other bytes under its name (renamed in, as this process has it mapped)
    bad = tmp_path / "bad.so"
    bad.write_bytes(lib.read_bytes()[:100])
    os.replace(bad, lib)
    (manifest,) = tmp_path.glob("batched_*.json")
    assert read_manifest(manifest) is None
    assert compile_shared(source).columna_answer() == 42
    assert read_manifest(manifest) is not None


def test_the_kernel_cache_is_keyed_by_the_cpu_target(tmp_path, monkeypatch):
    """``-march=native`` builds for this CPU: a cache shared with another CPU (an NFS home)
    must not hand that CPU this library (it would die on an illegal instruction)."""
    from columna_gym.regulatory import simd

    monkeypatch.setenv("COLUMNA_CACHE_DIR", str(tmp_path))
    cc = simd._compiler()
    here = simd.native_target(cc)
    assert "march" in here or "target-cpu" in here  # gcc's or clang's expansion of native
    source = "int columna_answer(void) { return 42; }\n"
    assert simd.compile_shared(source).columna_answer() == 42
    monkeypatch.setattr(simd, "native_target", lambda cc: here + " -mno-avx2")
    assert simd.compile_shared(source).columna_answer() == 42
    assert len(list(tmp_path.glob("batched_*.so"))) == 2  # one library per target
