"""The scripts refuse bad input before they write anything (they wrote over shipped files)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_curves_refuses_a_folder_without_training_runs(tmp_path):
    """A typo (or ``--help`` read as the folder) wrote three empty axes over the docs' PNG."""
    (tmp_path / "docs").mkdir()
    proc = _run("rl_campaign/curves.py", str(tmp_path / "nothing"), cwd=tmp_path)
    assert proc.returncode == 2 and "no seed* training folders" in proc.stderr
    assert not list((tmp_path / "docs").iterdir())


def test_hybrid_thresholds_help_runs_nothing(tmp_path):
    """It had no argument parsing: ``--help`` ran the calibration over the shipped file."""
    shipped = ROOT / "src" / "supervisors" / "data" / "hybrid_thresholds.json"
    before = shipped.stat().st_mtime_ns
    proc = _run("hybrid_thresholds.py", "--help", cwd=tmp_path)
    assert proc.returncode == 0 and "--out" in proc.stdout
    assert shipped.stat().st_mtime_ns == before


def test_train_rl_policy_refuses_before_training(tmp_path):
    """``--seed 0`` (docs/rl.md's old command) was read as ``--seeds 0`` and trained config
    RL over its shipped seed-0 policy; a settings error was a traceback after the imports."""
    proc = _run("train_rl_policy.py", "--steps", "10", "--seed", "0", cwd=tmp_path)
    assert proc.returncode == 2 and "unrecognized arguments: --seed" in proc.stderr
    out = tmp_path / "x"
    proc = _run("train_rl_policy.py", "--steps", "0", "--no-ship", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2 and "total_steps=0" in proc.stderr and not out.exists()
