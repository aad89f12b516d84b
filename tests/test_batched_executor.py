"""The batched executor keeps the pool's contract: a group that raises inside a batch gets
the failure record of its exception's class and the others finish; a group that overruns
the time limit inside a batch gets a timeout record."""

import sys

import pytest

from benchmarks import CONFIGS, Config, Store, register_config, run_sweep, suite_groups
from benchmarks.executors import BatchedPool

SUPERVISORS = """
import threading
import numpy as np
from supervisors.llm.errors import CriticLoopLimitError

class _OnSeed1:
    def reset(self, *, seed=None, info=None):
        self.seed = seed
    def act(self, obs, info):
        if self.seed == 1:
            self.misbehave()
        return np.array([0.99, 0.01], np.float32)

class Raises(_OnSeed1):
    def misbehave(self):
        raise CriticLoopLimitError("seed 1 gives up")

class Blocks(_OnSeed1):
    def misbehave(self):
        threading.Event().wait()  # forever: only the time limit ends it
"""


@pytest.fixture
def sups(tmp_path):
    """``T_raises`` and ``T_blocks``: batchable, misbehaving on seed 1 only."""
    (tmp_path / "misbehaving_sups.py").write_text(SUPERVISORS)
    before = dict(CONFIGS)
    sys.path.insert(0, str(tmp_path))
    for cls in ("Raises", "Blocks"):
        register_config(
            Config(
                name=f"T_{cls.lower()}",
                backend="mpc",
                supervisor=f"import:misbehaving_sups:{cls}",
                protocol="agent",
                stochastic=True,
                batchable=True,
            )
        )
    yield
    sys.path.remove(str(tmp_path))
    CONFIGS.clear()
    CONFIGS.update(before)


def _by_seed(out, config):
    recs = [r for r in Store(out).records() if r["config"] == config]
    by: dict[int, list[dict]] = {}
    for r in recs:
        by.setdefault(r["seed"], []).append(r)
    return by


def test_a_group_that_raises_in_a_batch_fails_alone_with_its_class(tmp_path, sups):
    groups = suite_groups("nominal", ["T_raises", "C1_agent_backend"], 3, horizon_min=5.0)
    jobs = BatchedPool(workers=1).jobs(groups)
    assert [(j.batched, len(j.groups)) for j in jobs] == [(True, 3), (True, 1)]
    res = run_sweep(
        "nominal",
        configs=["T_raises", "C1_agent_backend"],
        seeds=3,
        out=tmp_path / "s",
        workers=1,
        horizon_min=5.0,
    )
    assert len(res.ran) == 4 and res.failed_cells == 5
    by = _by_seed(tmp_path / "s", "T_raises")
    assert {r["failure_class"] for r in by[1]} == {"critic_limit"} and len(by[1]) == 5
    assert all(r["failure"].startswith("CriticLoopLimitError: seed 1") for r in by[1])
    assert all(r["status"] == "done" for s in (0, 2) for r in by[s]) and len(by[0]) == 5
    ref = _by_seed(tmp_path / "s", "C1_agent_backend")[0]
    assert all(r["status"] == "done" and r["batch_size"] == 1 for r in ref)


@pytest.mark.integration
def test_the_batched_path_honours_the_group_timeout(tmp_path, sups):
    """A group that never answers inside a batch is timed out at a generous 30 s (the other
    groups of its batch, a second each, rerun one by one and finish)."""
    res = run_sweep(
        "nominal",
        configs=["T_blocks"],
        seeds=3,
        out=tmp_path / "t",
        workers=1,
        horizon_min=5.0,
        timeout_s=30.0,
    )
    by = _by_seed(tmp_path / "t", "T_blocks")
    assert {r["failure_class"] for r in by[1]} == {"timeout"} and len(by[1]) == 5
    assert all(r["failure"].startswith("timeout: group exceeded 30 s") for r in by[1])
    assert all(r["status"] == "done" for s in (0, 2) for r in by[s])
    assert res.failed_cells == 5 and len(res.ran) == 3
