"""The embedded server supervised: a slot's llama.cpp process killed (SIGKILL) mid-sweep is
restarted, logged and counted, and every cell of the sweep is done."""

from __future__ import annotations

import os
import signal
import time

import pytest

from benchmarks.runner import run_sweep
from benchmarks.store import Store
from conftest import child_processes


def _slot_processes() -> list[int]:
    """The llama.cpp servers this process started (its children running llama_cpp.server)."""
    return child_processes(b"llama_cpp.server")


@pytest.mark.integration
def test_a_killed_slot_is_restarted_and_no_cell_fails(tmp_path):
    killed = []
    others = set(_slot_processes())  # e.g. the session's shared server: not this sweep's

    def kill_a_slot(gid, i, n, counts):  # once the first group is stored, three remain
        if i == 1:
            pids = sorted(set(_slot_processes()) - others)
            assert len(pids) == 2
            os.kill(pids[-1], signal.SIGKILL)
            killed.append(pids[-1])
            # the driver waits here until the supervisor has a new process in its place
            deadline = time.monotonic() + 120
            while not (set(_slot_processes()) - others - set(pids)):
                assert time.monotonic() < deadline, "the killed slot was not restarted"
                time.sleep(0.1)

    res = run_sweep(
        "nominal",
        configs=["C2_v2", "C3_v2"],  # the configurations whose cells SmolLM2 completes
        seeds=2,
        out=tmp_path,
        horizon_min=5,
        workers=2,
        embedded_slots=2,
        progress=kill_a_slot,
    )
    assert killed and res.failed_cells == 0 and len(res.ran) == 4
    recs = Store(tmp_path).records()
    assert len(recs) == 20 and all(r["status"] == "done" for r in recs)
    (restart,) = Store(tmp_path).runs()[-1]["server_restarts"]
    assert restart["slot"] == 1 and restart["exit_code"] == -signal.SIGKILL
    assert restart["pid"] != killed[0]
