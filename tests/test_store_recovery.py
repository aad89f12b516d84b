"""A store that survives: a corrupt group file is named and its group rerun; a store that
cannot be written stops the sweep with one line naming the path, and the next run finds the
store consistent."""

from __future__ import annotations

import shutil

import pytest

from benchmarks.cli import main
from benchmarks.runner import run_sweep
from benchmarks.store import Store, StoreWriteError, atomic_write
from benchmarks.work import experiment_view

SWEEP = {"suite": "nominal", "configs": ["C0", "C1_x1"], "seeds": 1}


def _sweep(out, **kw):
    return run_sweep("nominal", configs=["C0", "C1_x1"], seeds=1, out=out, workers=1, **kw)


def test_scan_names_a_truncated_group_file_and_moves_it_aside(tmp_path):
    st = Store.open(tmp_path, sweep=SWEEP)
    st.commit("good", {"records": [{"cell_id": "a", "iae": 1.0}], "traj": {}})
    st.commit("cut", {"records": [{"cell_id": "b", "iae": 2.0}], "traj": {}})
    path = st.groups_dir / "cut.json"
    path.write_bytes(path.read_bytes()[:7])  # a write cut short
    done, corrupt = st.scan()
    assert done == {"good"} and corrupt == [path]
    assert not path.exists() and (st.groups_dir / "cut.json.corrupt").exists()
    assert st.scan() == ({"good"}, [])  # moved aside once, not reported again


def test_a_corrupt_archive_undoes_its_group(tmp_path):
    import numpy as np

    st = Store.open(tmp_path, sweep=SWEEP)
    st.commit("g", {"records": [{"cell_id": "a"}], "traj": {"arm": {"y": np.arange(50.0)}}})
    npz = st.groups_dir / "g.npz"
    npz.write_bytes(npz.read_bytes()[:-30])  # the zip's central directory lost
    done, corrupt = st.scan()
    assert done == set() and corrupt == [npz]
    assert not (st.groups_dir / "g.json").exists()  # the marker moved too: the group reruns


def test_atomic_write_names_the_path_and_leaves_nothing(tmp_path):
    target = tmp_path / "gone" / "x.json"  # a directory that is not there
    with pytest.raises(StoreWriteError, match=r"cannot write .*gone/x\.json"):
        atomic_write(target, b"{}")
    assert not (tmp_path / "gone").exists()
    # a written file has the mode open() gives (mkstemp's 0600 would hide results from others)
    import os
    import stat

    umask = os.umask(0o022)  # a umask under which mkstemp's 0600 would show
    try:
        atomic_write(tmp_path / "y.json", b"{}")
    finally:
        os.umask(umask)
    assert stat.S_IMODE((tmp_path / "y.json").stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["y.json"]  # no temporary left beside it


def test_a_rerun_without_trajectories_leaves_none_of_the_earlier_run(tmp_path):
    store = Store(tmp_path)
    store.groups_dir.mkdir(parents=True)
    arm = {"t_min": [0.0, 5.0], "y_D": [0.99, 0.99]}
    store.commit("g", {"records": [{"cell_id": "g__a"}], "traj": {"a": arm}})
    assert store.trajectory("g", "a")
    store.commit("g", {"records": [{"cell_id": "g__a", "status": "failed"}], "traj": {}})
    assert not (store.groups_dir / "g.npz").exists()
    with pytest.raises(FileNotFoundError):  # what readers take for "no trajectories"
        store.trajectory("g", "a")


@pytest.mark.integration
def test_a_truncated_group_is_rerun_alone_with_the_same_records(tmp_path):
    first = _sweep(tmp_path)
    assert len(first.ran) == 2 and first.failed_cells == 0
    st = Store(tmp_path)
    before = {r["cell_id"]: experiment_view(r) for r in st.records()}
    victim = sorted(first.ran)[0]
    path = st.groups_dir / f"{victim}.json"
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    again = _sweep(tmp_path)
    assert again.corrupt == [str(path)] and again.ran == [victim]
    assert sorted(again.skipped) == sorted(set(first.ran) - {victim})
    after = {r["cell_id"]: experiment_view(r) for r in st.records()}
    assert after == before
    assert st.runs()[-1]["corrupt"] == [str(path)]


@pytest.mark.integration
def test_an_unwritable_store_stops_with_one_line_and_resumes(tmp_path, capsys):
    out = tmp_path / "sweep"
    groups = out / "groups"

    def break_store(gid, i, n, counts):  # after the first commit, the directory goes away
        if i == 1:
            shutil.rmtree(groups)
            groups.write_text("not a directory")

    with pytest.raises(StoreWriteError, match=r"cannot write .*groups/"):
        _sweep(out, progress=break_store, batched=False)
    assert Store(out).runs()[-1]["interrupted"] == "StoreWriteError"
    groups.unlink()
    groups.mkdir()
    res = _sweep(out)
    assert res.failed_cells == 0 and len(res.ran) == 2
    assert not list(groups.glob("*.tmp"))
    # through the command line: one line naming the path, a non-zero exit; then it resumes
    shutil.rmtree(groups)
    groups.write_text("not a directory")
    args = ["run", "nominal", "--configs", "C0,C1_x1", "--seeds", "1", "--workers", "1"]
    capsys.readouterr()
    assert main([*args, "--out", str(out), "--no-progress"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("columna-bench: error: StoreWriteError: cannot write ")
    assert "sweep/groups" in err[-1] and "Traceback" not in "\n".join(err)
    groups.unlink()
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    assert len(Store(out).records()) == 10


def test_a_rerun_whose_records_fail_to_write_leaves_its_group_undone(tmp_path, monkeypatch):
    """A rerun writes its trajectories, then its records: the earlier records go first, so a
    failure between the two (a full disk, a kill) never pairs them with the new archive."""
    import numpy as np

    from benchmarks import store as store_mod

    st = Store.open(tmp_path, sweep=SWEEP)
    st.commit("g", {"records": [{"cell_id": "a", "status": "failed"}], "traj": {}})
    real = store_mod.atomic_write

    def full_disk(path, data):
        if path.suffix == ".json":
            raise StoreWriteError(f"cannot write {path}: No space left on device")
        real(path, data)

    monkeypatch.setattr(store_mod, "atomic_write", full_disk)
    with pytest.raises(StoreWriteError):
        st.commit("g", {"records": [{"cell_id": "a"}], "traj": {"arm": {"y": np.arange(3.0)}}})
    assert "g" not in st.done_ids()  # it runs again; the old record does not claim the archive


def test_a_torn_run_log_and_a_corrupt_group_file_are_named_not_fatal(tmp_path, caplog):
    from benchmarks.store import StoreCorruptError

    st = Store.open(tmp_path, sweep=SWEEP)
    st.log_run({"started": "a"})
    with (tmp_path / "runs.jsonl").open("a") as fh:
        fh.write('{"started": "2026-12-17T2')  # a disk that filled mid-append
    st.log_run({"started": "b"})  # on a line of its own, not glued to the torn one
    assert [r["started"] for r in st.runs()] == ["a", "b"]
    assert "runs.jsonl:2 is torn" in caplog.text
    st.commit("g", {"records": [{"cell_id": "a"}], "traj": {}})
    (st.groups_dir / "g.json").write_text('[{"cell_id": "a"')
    with pytest.raises(StoreCorruptError, match=r"g\.json is corrupt"):
        st.records()
