"""A missing optional extra ends in one line naming the extra to install."""

from __future__ import annotations

import sys

import pytest

from columna_gym.extras import MissingExtraError, require


def _block(monkeypatch, *modules):
    for m in modules:
        monkeypatch.setitem(sys.modules, m, None)  # import now raises ModuleNotFoundError


def test_report_without_the_plot_extra_writes_the_tables_and_names_it(
    tmp_path, monkeypatch, capsys
):
    from benchmarks.cli import main
    from benchmarks.runner import run_sweep

    run_sweep("nominal", configs=["C0"], out=tmp_path / "s", horizon_min=5.0)
    _block(monkeypatch, "matplotlib", "matplotlib.pyplot")
    # a core install reports: the tables, no figures, and one line naming the extra
    assert main(["report", str(tmp_path / "s")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'columna-gym[plot]'" in err[0]
    md = (tmp_path / "s" / "report" / "report.md").read_text()
    assert "C0" in md and ".png" not in md


def test_rl_and_sweep_extras_are_named(monkeypatch):
    _block(monkeypatch, "stable_baselines3", "ray")
    from supervisors.rl import RLSupervisor

    with pytest.raises(MissingExtraError, match=r"columna-gym\[rl\]"):
        RLSupervisor()
    from benchmarks.executors import RayExecutor

    with pytest.raises(MissingExtraError, match=r"columna-gym\[sweep\]"):
        RayExecutor()
    with pytest.raises(MissingExtraError, match="'qp' extra"):
        require("daqp_not_a_module", "qp")


def test_a_sweep_of_rl_configs_without_the_rl_extra_stops_before_any_cell(
    tmp_path, monkeypatch, capsys
):
    from benchmarks.cli import main

    _block(monkeypatch, "stable_baselines3")
    out = tmp_path / "rl"
    assert main(["run", "nominal", "--configs", "C0,RL", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'columna-gym[rl]'" in err[0], err
    assert not (out / "groups").exists() or not any((out / "groups").iterdir())
