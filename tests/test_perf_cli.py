"""``columna-bench perf`` runs end to end as a user runs it (a subprocess): every case
prints its line, and the accuracy it reports beside the speed holds. No timing is asserted
(the numbers are for reading, on whatever machine runs them)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

CASES = [
    "simulate 60-min F+20% vs scipy BDF",
    "simulate one 5-min call",
    "env.step 5 min, pid backend vs scipy loop",
    "env.step 5 min, mpc backend vs scipy loop",
    "gated step, pid backend",
    "gated step, mpc backend",
    "one decision, gate",
    "one decision, lsf",
    "one decision, clamp",
    "vector env N=64, pid: one column-step vs single env",
    "vector env N=64, mpc: one column-step vs single env",
    "batched gated step N=64, pid",
    "batched gated step N=64, mpc",
    "adversary search N=16 behind the gate vs row by row",
]


@pytest.mark.integration
def test_perf_prints_every_case_with_its_accuracy():
    exe = Path(sys.executable).parent / "columna-bench"
    out = subprocess.run([str(exe), "perf"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("columna-gym speed")
    for case in CASES:
        (line,) = [ln for ln in lines if ln.startswith(case)]
        ours = float(re.search(r"ours +([0-9.]+) ms", line).group(1))
        assert ours > 0, line
        if "| ratio" in line:
            assert float(re.search(r"ratio +([0-9.]+)x", line).group(1)) > 0, line
    diffs = {
        case: float(re.search(r"max \|diff\| ([0-9.e+-]+)", ln).group(1))
        for case in CASES
        for ln in lines
        if ln.startswith(case) and "max |diff|" in ln
    }
    # our integrator against scipy's BDF on the same right-hand side (both near rtol 1e-8)
    assert diffs[CASES[0]] < 1e-6
    assert diffs[CASES[2]] < 1e-5  # the env's PI step against the per-tick scipy loop
    # the vector env's rows against the single env: the same numbers
    assert diffs[CASES[9]] == 0.0 and diffs[CASES[10]] < 1e-9
    assert diffs[CASES[13]] == 0.0  # the batched adversary proposes what it does row by row
