"""A sweep exported as a Minari dataset round-trips (episode count, observations, actions,
rewards): the screening suite, headline16's four corners under TA and DR."""

from __future__ import annotations

import minari  # the "offline" extra (in [test])
import numpy as np
import pytest


def test_a_sweep_round_trips_through_minari(tmp_path, monkeypatch):
    from benchmarks.cells import Group
    from benchmarks.cli import main
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    out = tmp_path / "s"
    run_sweep("screening", configs=["C1_agent_backend"], out=out)
    assert main(["export-minari", str(out), "--dataset-id", "columna/screening-v0"]) == 0
    ds = minari.load_dataset("columna/screening-v0")
    recs = Store(out).records()
    assert ds.total_episodes == len(recs) == 40
    eps = list(ds.iterate_episodes())
    for ep, rec in zip(eps, recs, strict=True):
        gid = Group(rec["config"], (rec["F"], rec["zF"]), rec["submetric"], rec["seed"], ()).id
        tr = Store(out).trajectory(gid, rec["scenario"])
        assert np.array_equal(ep.observations, tr["obs"])
        assert np.array_equal(ep.actions, tr["actions"])
        assert ep.rewards.sum() == pytest.approx(-rec["iae"], abs=1e-9)
        assert len(ep.actions) == rec["steps"] == 12
        assert ep.infos["cost"].shape == (13, 1)
