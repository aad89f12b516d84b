"""One report over sweeps of one suite run apart (benchmarks.store.SweepSet)."""

import pytest

from benchmarks import Store, run_sweep
from benchmarks.cli import main
from benchmarks.report import write_report
from benchmarks.store import SweepSet, SweepSetError

pytestmark = pytest.mark.xdist_group("report_sets")


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    root = tmp_path_factory.mktemp("sets")
    run_sweep("nominal", configs=["C0"], out=root / "a", workers=1)
    run_sweep("nominal", configs=["C1_x1"], out=root / "b", workers=1)
    run_sweep("nominal", configs=["C0", "C1_x1"], out=root / "both", workers=2)
    return root


def test_a_report_over_two_sweeps_equals_the_report_of_one_sweep_of_both(sweeps):
    merged = write_report(sweeps / "a", sweeps / "b", out=sweeps / "merged")
    single = write_report(sweeps / "both")
    assert merged["configs"] == single["configs"] == ["C0", "C1_x1"]
    assert merged["cells"] == single["cells"] == 10
    # the statistics are of the records, not of where they were stored
    assert merged["per_scenario"] == single["per_scenario"]
    assert merged["headline"] == single["headline"]
    md = (sweeps / "merged" / "report.md").read_text()
    assert "sweep directories" in md and str(sweeps / "a") in md and str(sweeps / "b") in md
    assert not (sweeps / "a" / "report").exists()  # nothing written into the inputs


def test_a_set_reads_trajectories_from_the_directory_that_holds_them(sweeps):
    s = SweepSet([sweeps / "a", sweeps / "b"])
    rec = Store(sweeps / "b").records()[0]
    gid, arm = rec["cell_id"].replace("__" + rec["scenario"], ""), rec["scenario"]
    assert s.trajectory(gid, arm) and set(s.manifest()["sweep"]["configs"]) == {"C0", "C1_x1"}
    with pytest.raises(FileNotFoundError, match="no trajectories"):
        s.trajectory("nope", arm)


def test_sets_refuse_what_cannot_be_read_as_one(sweeps, tmp_path):
    with pytest.raises(SweepSetError, match="stored in both"):
        SweepSet([sweeps / "a", sweeps / "both"]).records()
    Store.open(tmp_path / "other", sweep={"suite": "headline16", "configs": ["C0"], "seeds": 1})
    with pytest.raises(SweepSetError, match="not of one suite"):
        SweepSet([sweeps / "a", tmp_path / "other"])
    short = {"suite": "nominal", "configs": ["C1"], "seeds": 1, "horizon_min": 60.0}
    Store.open(tmp_path / "short", sweep=short)
    with pytest.raises(SweepSetError, match=r"horizon 60\.0"):  # cells of other lengths
        SweepSet([sweeps / "a", tmp_path / "short"])
    with pytest.raises(SweepSetError, match="needs out="):
        write_report(sweeps / "a", sweeps / "b")
    assert main(["report", str(sweeps / "a"), str(sweeps / "b")]) == 2
    assert main(["report", str(sweeps / "a"), str(sweeps / "b"), "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "report.md").exists()


def test_a_report_is_written_when_every_cell_failed_or_trajectories_are_missing(
    tmp_path, monkeypatch, sweeps
):
    """The sweep one most needs a report for: every nominal cell failed (the log-scaled
    figure raised on no positive value); and a stored group whose trajectories are gone
    (the tray heatmap raised FileNotFoundError where the dashboard skips it)."""
    import shutil

    (tmp_path / "boomsup.py").write_text(
        "class Boom:\n"
        "    def reset(self, *, seed=None, info=None):\n"
        "        pass\n"
        "    def act(self, obs, info):\n"
        "        raise RuntimeError('boom')\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    run_sweep("nominal", configs=["import:boomsup:Boom"], out=tmp_path / "boom", workers=1)
    assert all(r["status"] == "failed" for r in Store(tmp_path / "boom").records())
    assert main(["report", str(tmp_path / "boom"), "--out", str(tmp_path / "r1")]) == 0
    assert (tmp_path / "r1" / "per_scenario_iae.png").exists()
    copy = tmp_path / "a"
    shutil.copytree(sweeps / "a", copy)
    for npz in (copy / "groups").glob("*.npz"):
        npz.unlink()
    assert main(["report", str(copy), "--out", str(tmp_path / "r2")]) == 0
