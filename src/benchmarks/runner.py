"""Sweeps as library functions: ``run_cell`` and ``run_sweep`` (the CLI is a thin layer)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from .cells import Group, suite_groups
from .configs import get_config
from .store import Store
from .work import RETRYABLE, run_group

__all__ = ["SweepResult", "run_cell", "run_sweep"]


def run_cell(
    *,
    config: str,
    op=(1.0, 0.5),
    scenario: str,
    submetric: str = "nominal",
    seed: int = 0,
    endpoint: dict | None = None,
) -> SimpleNamespace:
    """One cell, in process. (A config whose controller is reused across arms gives the
    arm's value after the arms before it only in a sweep, which runs them in order.)"""
    import gymnasium as gym

    import columna_gym
    from columna_gym.scenarios import build_scenario

    cfg = get_config(config)
    build_scenario(scenario, op=tuple(op), protocol=cfg.protocol)  # names the valid arms
    gym.make(
        columna_gym.ENV_ID,
        op=tuple(op),
        submetric=submetric,  # validates op, submetric
        **cfg.env_kwargs(),
    ).close()
    with _llm_endpoint([cfg.name], endpoint) as ep:
        out = run_group(Group(cfg.name, tuple(op), submetric, seed, (scenario,)), endpoint=ep)
    return SimpleNamespace(**out["records"][0])


@dataclass
class SweepResult:
    out: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed_cells: int = 0
    wall_s: float = 0.0


@contextlib.contextmanager
def _llm_endpoint(configs: list[str], endpoint: dict | None):
    needs = any(get_config(c).supervisor == "llm" for c in configs)
    if endpoint is not None or not needs:
        yield endpoint
        return
    from supervisors.llm.local import local_server

    with local_server() as ep:  # the embedded default, shared by all LLM cells
        yield {"base_url": ep.base_url, "model": ep.model}


def _failure_records(group: Group, message: str) -> list[dict]:
    from .work import _base

    klass = "timeout" if message.startswith("timeout") else "error"
    return [
        {
            **_base(c),
            "status": "failed",
            "failure_class": klass,
            "failure": message,
            "iae": float("inf"),
            "iae_tracking": float("inf"),
            "score": float("inf"),
            "steps": 0,
            "cycle_wall_s": [],
            "gate": [],
            "llm_cycles": [],
        }
        for c in group.cells()
    ]


def run_sweep(
    suite: str,
    *,
    configs: list[str],
    seeds: int = 1,
    out: str | Path,
    executor: str = "local",
    workers: int | None = None,
    timeout_s: float = 1800.0,
    address: str | None = None,
    endpoint: dict | None = None,
    retry_failed: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
) -> SweepResult:
    """Run every group of the suite not yet in ``out``; commit each as it finishes."""
    groups = suite_groups(suite, configs, seeds)
    sweep = {"suite": suite, "configs": list(configs), "seeds": seeds}
    store = Store.open(out, sweep=sweep)
    done = store.done_ids()
    if retry_failed:  # a second pass restricted to infrastructure failures
        done = {
            d
            for d in done
            if not any(r.get("failure_class") in RETRYABLE for r in _group_records(store, d))
        }
    todo = [g for g in groups if g.id not in done]
    res = SweepResult(out=Path(out), skipped=[g.id for g in groups if g.id in done])
    t0 = time.perf_counter()
    with _llm_endpoint(configs, endpoint) as ep:
        if executor == "local":
            from .executors import LocalPool

            ex = LocalPool(workers=workers, timeout_s=timeout_s, endpoint=ep)
        elif executor == "ray":
            from .executors import RayExecutor

            ex = RayExecutor(address=address, num_cpus=workers, timeout_s=timeout_s, endpoint=ep)
        else:
            raise ValueError(f"unknown executor {executor!r}; valid: local, ray")
        for i, (group, result, error) in enumerate(ex.run(todo), start=1):
            if result is None:
                result = {"records": _failure_records(group, error or "error"), "traj": {}}
            store.commit(group.id, result)
            res.ran.append(group.id)
            res.failed_cells += sum(r["status"] != "done" for r in result["records"])
            if progress:
                progress(group.id, i, len(todo))
    res.wall_s = time.perf_counter() - t0
    return res


def _group_records(store: Store, group_id: str) -> list[dict]:
    import json

    path = store.groups_dir / f"{group_id}.json"
    return json.loads(path.read_text()) if path.exists() else []
