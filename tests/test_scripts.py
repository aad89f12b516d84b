"""The scripts refuse bad input before they write anything (they wrote over shipped files)."""

from __future__ import annotations

import importlib.util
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


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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


def test_shipping_a_policy_leaves_no_stale_side_file(tmp_path):
    """A shipped policy is loaded with the observation normalization beside it: a new policy
    trained without one left the old ``.vecnorm.pkl`` there, which the loader then applied."""
    mod = _module("train_rl_policy")
    run, ship = tmp_path / "run", tmp_path / "ship"
    run.mkdir(), ship.mkdir()
    (run / "model.zip").write_bytes(b"new policy")
    (run / "model.policy.json").write_text("{}")
    dest = ship / "ppo_seed0.zip"
    dest.write_bytes(b"old policy")
    dest.with_suffix(".vecnorm.pkl").write_bytes(b"old normalization")
    mod._ship(run, dest)
    assert dest.read_bytes() == b"new policy"
    assert dest.with_suffix(".policy.json").read_text() == "{}"
    assert not dest.with_suffix(".vecnorm.pkl").exists()
    assert sorted(p.name for p in ship.iterdir()) == ["ppo_seed0.policy.json", "ppo_seed0.zip"]


def test_noise_tolerance_refuses_bad_z_before_running(tmp_path):
    out = tmp_path / "sweep"
    proc = _run("noise_tolerance.py", "run", "--z", "1.5,x", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2 and "--z" in proc.stderr and not out.exists()
    for bad in ("-1", "inf"):  # the gate's own check (the script's let inf through)
        proc = _run("noise_tolerance.py", "run", "--z", bad, "--out", str(out), cwd=tmp_path)
        assert proc.returncode == 2 and "noise_tolerance=" in proc.stderr and not out.exists()


def test_the_noise_report_counts_what_its_columns_say(tmp_path):
    """docs/gate.md's noise tables are this report: hand-made decisions, every column
    counted. A cell that failed with an error is not run-fatal; a draw is a seed, not a cell;
    the cycle-0 columns count cycle 0 only; an unlabelled block is no false alarm."""
    import json

    def d(cycle, verdict, unsafe, margin):
        return {
            "cycle": cycle,
            "verdict": verdict,
            "shadow_unsafe": unsafe,
            "shadow_margin": margin,
        }

    def cell(seed, scenario, failure, *gate):
        return {
            "config": "Z1p5_spec",
            "F": 1.0,
            "zF": 0.5,
            "scenario": scenario,
            "submetric": "disturbance_rejection",
            "condition": "analyzer",
            "seed": seed,
            "status": "done" if failure is None else "failed",
            "failure_class": failure,
            "gate": list(gate),
        }

    up, down = "F_step_+20pct", "F_step_-20pct"
    records = [
        cell(0, up, "gate_fatal", d(0, "block", False, 1e-4), d(1, "admit", True, -2e-3)),
        cell(0, down, None, d(0, "block", False, 1e-4), d(1, "block", None, None)),
        cell(
            1,
            up,
            None,
            d(0, "admit", False, 1e-4),
            d(1, "admit", True, -5e-4),
            d(2, "block", True, -3e-3),
            d(3, "block", False, 2e-4),
        ),
        cell(2, up, "error"),
    ]
    (tmp_path / "s" / "groups").mkdir(parents=True)
    (tmp_path / "s" / "manifest.json").write_text("{}")
    (tmp_path / "s" / "groups" / "g.json").write_text(json.dumps(records))
    head, _, row = _module("noise_tolerance").report([str(tmp_path / "s")]).splitlines()
    cols = dict(
        zip(
            [c.strip() for c in head.strip("|").split("|")],
            [c.strip().split(" ")[0] for c in row.strip("|").split("|")],  # counts, no CIs
            strict=True,
        )
    )
    assert cols["seeds"] == "0–2" and cols["run-fatal cells"] == "1/4"
    assert cols["draws with a cycle-0 false alarm"] == "1/3"  # seed 0's two cells: one draw
    assert cols["cycle-0 false alarms"] == "2/3" and cols["false alarms"] == "3/4"
    assert cols["misses"] == "2/3" and cols["misses > 0.0015"] == "1/2"


def test_the_noise_run_fails_when_cells_could_not_run(tmp_path, monkeypatch):
    """A configuration error is a failed cell, not a gate's verdict: the run says so and
    exits 1 (it exited 0 over 160 such cells)."""
    import json
    from types import SimpleNamespace

    mod = _module("noise_tolerance")
    out = tmp_path / "s"

    def fake_sweep(*_, out, **__):
        out = Path(out)
        (out / "groups").mkdir(parents=True)
        (out / "manifest.json").write_text("{}")
        broken = {"config": "Z1p5_spec", "failure_class": "error", "failure": "boom"}
        (out / "groups" / "g.json").write_text(json.dumps([broken]))
        return SimpleNamespace(ran=["g"], skipped=[])

    monkeypatch.setattr(mod, "run_sweep", fake_sweep)
    monkeypatch.setattr(sys, "argv", ["noise_tolerance.py", "run", "--z", "1.5", "--out", str(out)])
    assert mod.main() == 1
