"""Sweeps as library functions: ``run_cell`` and ``run_sweep`` (the CLI is a thin layer)."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace

from columna_gym.spec import NOMINAL_OP
from supervisors.llm.client import RetryPolicy
from supervisors.llm.endpoints import EndpointSpec

from .cells import Group, default_seeds, paired_order, suite_groups
from .configs import get_config
from .llm import check_sampling, expand_configs, llm_runtime
from .store import Store
from .work import RETRYABLE, failed_record, run_group

__all__ = ["SweepResult", "check_supervisors", "run_cell", "run_sweep", "sweep_groups"]


def run_cell(
    *,
    config: str,
    op=NOMINAL_OP,
    scenario: str,
    submetric: str = "nominal",
    seed: int = 0,
    endpoint: EndpointSpec | dict | None = None,
    horizon_min: float | None = None,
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
    with llm_runtime([cfg.name], endpoints=_as_specs(endpoint)) as llm:
        group = Group(cfg.name, tuple(op), submetric, seed, (scenario,), horizon_min)
        out = run_group(group, llm=llm)
    return SimpleNamespace(**out["records"][0])


def _execute(
    todo: list[Group],
    finish: Callable[[Group, dict], None],
    *,
    batched: bool,
    executor: str,
    workers: int | None,
    timeout_s: float,
    address: str | None,
    llm,
    on_start: Callable[[Group], None] | None,
) -> None:
    """Run ``todo``, handing each group's result to ``finish`` as it ends."""
    if batched:
        from .batched import batchable, batches, run_batch

        # the vector env runs the exact column only (no analyzers, the nominal plant)
        vec = [g for g in todo if batchable(g.config) and g.condition == "exact"]
        todo = [g for g in todo if not (batchable(g.config) and g.condition == "exact")]
        for batch in batches(vec):
            if on_start:
                for g in batch:
                    on_start(g)
            for group, result in run_batch(batch):
                finish(group, result)
    if not todo:
        return
    if executor == "local":
        from .executors import LocalPool

        ex = LocalPool(workers=workers, timeout_s=timeout_s, llm=llm)
    else:
        from .executors import RayExecutor

        ex = RayExecutor(address=address, num_cpus=workers, timeout_s=timeout_s, llm=llm)
    for group, result, error in ex.run(todo, on_start=on_start):
        if result is None:
            result = {"records": _failure_records(group, error or "error"), "traj": {}}
        finish(group, result)


def _interruption(exc: BaseException) -> str:
    """What stopped a sweep before its end, as its run entry names it."""
    if isinstance(exc, SystemExit) and isinstance(exc.code, int) and exc.code > 128:
        try:
            return signal.Signals(exc.code - 128).name  # the CLI exits 128 + signal
        except ValueError:
            pass
    return type(exc).__name__


@dataclass
class SweepResult:
    """What a sweep did: groups run now, groups skipped as already stored, failed cells,
    and the LLM retries and seconds waited on them."""

    out: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed_cells: int = 0
    llm_retries: int = 0
    llm_wait_s: float = 0.0
    wall_s: float = 0.0


def _as_specs(endpoint) -> list[EndpointSpec] | None:
    """``endpoint=`` as a list of validated specs (a dict is the old ``base_url``/``model``)."""
    if endpoint is None:
        return None
    if isinstance(endpoint, EndpointSpec):
        return [endpoint.validate()]
    if isinstance(endpoint, dict):
        d = dict(endpoint)
        return [EndpointSpec(name=d.pop("name", "endpoint"), **d).validate()]
    return [e.validate() for e in endpoint]


def _failure_records(group: Group, message: str) -> list[dict]:
    return [failed_record(c, message=message) for c in group.cells()]


def sweep_groups(
    suite: str,
    *,
    configs: list[str],
    seeds: int | None = None,
    first_seed: int = 0,
    endpoints: list[EndpointSpec] | None = None,
    horizon_min: float | None = None,
    conditions: tuple[str, ...] | None = None,
) -> list[Group]:
    """The groups a sweep runs (LLM configs once per endpoint when several are given)."""
    names = [e.name for e in endpoints] if endpoints else []
    seeds = default_seeds(suite) if seeds is None else seeds
    groups = suite_groups(
        suite,
        expand_configs(configs, names),
        seeds,
        horizon_min=horizon_min,
        first_seed=first_seed,
        conditions=conditions,
    )
    check_sampling(groups, endpoints)
    return groups


def check_supervisors(configs: list[str]) -> None:
    """Import and construct every ``import:module:Class`` supervisor before any cell runs."""
    from .configs import SupervisorImportError

    for c in configs:
        cfg = get_config(c)
        if cfg.supervisor.startswith("import:"):
            try:
                cfg.supervisor_factory()
            except SupervisorImportError:
                raise
            except Exception as exc:
                raise SupervisorImportError(
                    f"{cfg.supervisor}: constructing it failed: {type(exc).__name__}: {exc}"
                ) from None


def run_sweep(
    suite: str,
    *,
    configs: list[str],
    seeds: int | None = None,
    first_seed: int = 0,
    out: str | Path,
    executor: str = "local",
    workers: int | None = None,
    timeout_s: float = 1800.0,
    address: str | None = None,
    endpoint: EndpointSpec | dict | list | None = None,
    record: str | Path | None = None,
    replay: str | Path | None = None,
    embedded_slots: int | None = None,
    retry: RetryPolicy | None = None,
    horizon_min: float | None = None,
    retry_failed: bool = False,
    progress: Callable[[str, int, int, dict], None] | None = None,
    on_start: Callable[[Group], None] | None = None,
    batched: bool = True,
    conditions: tuple[str, ...] | None = None,
) -> SweepResult:
    """Run every group of the suite not yet in ``out``; commit each as it finishes.

    ``endpoint``: one spec, several (then each LLM config runs once per endpoint as
    ``config@name``), or ``None`` for the embedded default. ``record`` writes every LLM
    group's transcript to that directory; ``replay`` reruns from one with no request.
    ``timeout_s`` limits each group from when a worker starts it. ``seeds`` (default: the
    suite's, five for ``doe``) run from ``first_seed`` (a DoE confirmation: 5).
    ``batched`` (local executor): the deterministic configurations run in process on the
    native vector env, up to 64 groups per env (no per-group time limit there); the rest
    go to the worker pool. ``conditions``: the measurement/plant conditions to run
    (``cells.CONDITIONS``; default: the suite's).
    """
    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor {executor!r}; valid: local, ray")
    specs = _as_specs(endpoint)
    if replay is not None:
        specs = None  # the recorded endpoints, read by llm_runtime
    seeds = default_seeds(suite) if seeds is None else seeds
    check_supervisors(configs)
    if replay is None:
        check_sampling(
            suite_groups(suite, expand_configs(configs, [s.name for s in specs or ()]), seeds),
            specs,
        )
    if embedded_slots is None:  # one embedded server process per concurrent worker
        cores = os.cpu_count() or 1
        embedded_slots = min(workers or cores, cores)
    t0 = time.perf_counter()
    started = datetime.now(UTC).isoformat()
    with llm_runtime(
        configs,
        endpoints=specs,
        executor=executor,
        record=record,
        replay=replay,
        embedded_slots=embedded_slots,
        retry=retry,
    ) as llm:
        names = list(llm.endpoints) if llm is not None else []
        expanded = expand_configs(configs, names)
        groups = suite_groups(
            suite,
            expanded,
            seeds,
            horizon_min=horizon_min,
            first_seed=first_seed,
            conditions=conditions,
        )
        sweep = {"suite": suite, "configs": expanded, "seeds": seeds}
        if conditions is not None:
            sweep["conditions"] = list(conditions)
        if horizon_min is not None:
            sweep["horizon_min"] = horizon_min
        if first_seed:
            sweep["first_seed"] = first_seed
        store = Store.open(out, sweep=sweep)
        done = store.done_ids()
        if retry_failed:  # a second pass restricted to infrastructure failures
            done = {
                d
                for d in done
                if not any(r.get("failure_class") in RETRYABLE for r in store.group_records(d))
            }
        todo = paired_order([g for g in groups if g.id not in done])
        res = SweepResult(out=Path(out), skipped=[g.id for g in groups if g.id in done])
        n_todo, count = len(todo), 0

        def finish(group: Group, result: dict) -> None:
            nonlocal count
            count += 1
            store.commit(group.id, result)
            res.ran.append(group.id)
            recs = result["records"]
            failed = sum(r["status"] != "done" for r in recs)
            retries = sum(int(r.get("llm_retries") or 0) for r in recs)
            res.failed_cells += failed
            res.llm_retries += retries
            res.llm_wait_s += sum(float(r.get("llm_wait_s") or 0.0) for r in recs)
            if progress:
                progress(group.id, count, n_todo, {"failed": failed, "retries": retries})

        interrupted = None
        try:
            _execute(
                todo,
                finish,
                batched=batched and executor == "local",
                executor=executor,
                workers=workers,
                timeout_s=timeout_s,
                address=address,
                llm=llm,
                on_start=on_start,
            )
        except BaseException as exc:  # Ctrl-C, SIGTERM (the CLI's SystemExit): log, re-raise
            interrupted = _interruption(exc)
            raise
        finally:
            res.wall_s = time.perf_counter() - t0
            entry = {
                "started": started,
                "wall_s": res.wall_s,
                "ran": len(res.ran),
                "skipped": len(res.skipped),
                "failed_cells": res.failed_cells,
                "executor": executor,
                "endpoints": llm.manifest() if llm is not None else [],
            }
            if interrupted is not None:
                entry["interrupted"] = interrupted
            store.log_run(entry)
    return res
