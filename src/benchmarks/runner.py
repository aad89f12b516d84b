"""Sweeps as library functions: ``run_cell`` and ``run_sweep`` (the CLI is a thin layer)."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace

from columna_gym.spec import NOMINAL_OP
from columna_gym.validation import is_count, is_finite_real
from supervisors.llm.client import RetryPolicy
from supervisors.llm.endpoints import EndpointSpec
from supervisors.llm.limits import OutagePolicy

from .cells import SUITE_CONDITIONS, Group, default_seeds, paired_order, suite_groups
from .configs import UnknownConfigError, get_config
from .llm import check_sampling, expand_configs, llm_runtime
from .store import Store, StoreVersionError, StoreWriteError
from .work import RETRYABLE, failed_record, run_group

__all__ = [
    "SweepResult",
    "check_supervisors",
    "make_executor",
    "run_cell",
    "run_sweep",
    "sweep_groups",
]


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
    # validates op, submetric
    gym.make(columna_gym.ENV_ID, op=tuple(op), submetric=submetric, **cfg.env_kwargs()).close()
    with llm_runtime([cfg.name], endpoints=_as_specs(endpoint)) as llm:
        group = Group(cfg.name, tuple(op), submetric, seed, (scenario,), horizon_min=horizon_min)
        out = run_group(group, llm=llm)
    return SimpleNamespace(**out["records"][0])


EXECUTORS = ("local", "ray")


def check_executor(
    name: str, *, workers: int | None, timeout_s: float, llm_groups: int | None = None
) -> None:
    """The executor's settings, checked before anything starts (a dry run's too)."""
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; valid: {', '.join(EXECUTORS)}")
    if workers is not None and not (is_count(workers) and workers >= 0):
        raise ValueError(f"--workers / workers={workers!r}: an integer >= 0 (0: every core)")
    if not (is_finite_real(timeout_s) and timeout_s > 0):
        raise ValueError(f"--group-timeout / timeout_s={timeout_s!r}: positive seconds per group")
    if llm_groups is not None and not (is_count(llm_groups) and llm_groups >= 1):
        raise ValueError(f"--llm-groups / llm_groups={llm_groups!r}: an integer >= 1")


def make_executor(
    executor: str,
    *,
    batched: bool = True,
    workers: int | None = None,
    timeout_s: float = 1800.0,
    address: str | None = None,
    llm=None,
    llm_groups: int | None = None,
    on_health: Callable[[dict], None] | None = None,
):
    """The executor of a sweep: ``local`` (with ``batched``, the deterministic configurations
    batched on the vector env) or ``ray``; each ``run(groups)`` → (group, result, error).
    ``workers`` counts CPU work (processes / actors); ``llm_groups`` the LLM groups in
    flight per endpoint (default: the endpoint's ``max_concurrency``)."""
    from .executors import BatchedPool, LocalPool, RayExecutor

    check_executor(executor, workers=workers, timeout_s=timeout_s, llm_groups=llm_groups)
    kw = {"timeout_s": timeout_s, "llm": llm, "llm_groups": llm_groups, "on_health": on_health}
    if executor == "ray":
        return RayExecutor(address=address, num_cpus=workers, **kw)
    pool = BatchedPool if batched else LocalPool
    return pool(workers=workers, **kw)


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
    """What a sweep did: groups run now, groups skipped as already stored, group files found
    corrupt (moved aside, their groups run again), failed cells, and the LLM retries and
    seconds waited on them."""

    out: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    corrupt: list[str] = field(default_factory=list)
    failed_cells: int = 0
    #: the plan's stored cells that failed on infrastructure (``RETRYABLE``), whenever they
    #: ran: what ``--retry-failed`` would rerun
    retryable_cells: int = 0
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
    kw = {"horizon_min": horizon_min, "first_seed": first_seed, "conditions": conditions}
    groups = suite_groups(suite, expand_configs(configs, names), seeds, **kw)
    check_sampling(groups, endpoints)
    return groups


#: the extra each kind of supervisor needs (checked before any cell runs: one line naming it)
_SUPERVISOR_EXTRAS = {
    "rl": ("stable_baselines3", "rl"),
    "rl_unconstrained": ("stable_baselines3", "rl"),
}


def check_supervisors(configs: list[str]) -> None:
    """Check every configuration's extra is installed, and import and construct every
    ``import:module:Class`` supervisor, before any cell runs."""
    from columna_gym.extras import require

    from .configs import SupervisorImportError

    for c in configs:
        cfg = get_config(c)
        if cfg.supervisor in _SUPERVISOR_EXTRAS:
            require(*_SUPERVISOR_EXTRAS[cfg.supervisor], load=False)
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
    llm_groups: int | None = None,
    outage: OutagePolicy | None = None,
    on_health: Callable[[dict], None] | None = None,
) -> SweepResult:
    """Run every group of the suite not yet in ``out``; commit each as it finishes.

    ``endpoint``: one spec, several (then each LLM config runs once per endpoint as
    ``config@name``), or ``None`` for the embedded default. ``record`` writes every LLM
    group's transcript to that directory; ``replay`` reruns from one with no request.
    ``timeout_s`` limits each group from when a worker starts it. ``seeds`` (default: the
    suite's, five for ``doe``) run from ``first_seed`` (a DoE confirmation: 5).
    ``batched`` (local executor): the batchable configurations run on the native vector env,
    up to 64 groups per env, each batch under the time limit of one group; a batch that raises
    or overruns reruns its groups one by one (:class:`~benchmarks.executors.BatchedPool`).
    ``conditions``: the measurement/plant conditions to run (``cells.CONDITIONS``;
    default: the suite's). ``llm_groups``: LLM groups in flight per endpoint (default: its
    ``max_concurrency``: the sweep keeps that many requests in flight on any machine).
    ``outage``: when an endpoint counts as down and how long the sweep waits for it
    (:class:`~supervisors.llm.limits.OutagePolicy`); past it the sweep stops with
    ``EndpointOutageError``, its finished groups stored. ``on_health``: called about once a
    second with each endpoint's health (in flight, requests per minute, an outage).
    """
    ex_kw = {
        "batched": batched,
        "workers": workers,
        "timeout_s": timeout_s,
        "address": address,
        "llm_groups": llm_groups,
        "on_health": on_health,
    }
    check_executor(executor, workers=workers, timeout_s=timeout_s, llm_groups=llm_groups)
    plan = {"first_seed": first_seed, "horizon_min": horizon_min, "conditions": conditions}
    specs, seeds = _checked(suite, configs, seeds=seeds, endpoint=endpoint, replay=replay, **plan)
    started, t0 = datetime.now(UTC).isoformat(), time.perf_counter()
    slots = embedded_slots or min(workers or os.cpu_count() or 1, os.cpu_count() or 1)
    llm_kw = {"record": record, "replay": replay, "embedded_slots": slots, "retry": retry}
    ray_limiter = _start_ray(executor, address=address, workers=workers)
    with llm_runtime(
        configs, endpoints=specs, outage=outage, ray_limiter=ray_limiter, **llm_kw
    ) as llm:
        groups, sweep = _plan(suite, configs=configs, seeds=seeds, llm=llm, **plan)
        store = Store.open(out, sweep=_as_stored(out, sweep), same=same_sweep)
        todo, skipped, corrupt = _todo(store, groups, retry_failed=retry_failed)
        res = SweepResult(out=Path(out), skipped=skipped, corrupt=corrupt)
        log = _Log(store, res, progress, n=len(todo))
        try:
            _execute(todo, log, lambda: make_executor(executor, **ex_kw, llm=llm), on_start)
        finally:
            log.close(started=started, wall_s=time.perf_counter() - t0, executor=executor, llm=llm)
    log.res.retryable_cells = _retryable(store, groups)
    return log.res


def _as_stored(out, sweep: dict) -> dict:
    """``sweep`` compared as the store at ``out`` was written: without settings where it
    recorded none (written before they were); a configuration whose settings changed under
    its name since is refused by name."""
    try:
        old = Store(out).manifest().get("sweep") or {}
    except StoreVersionError:  # a new store (or no sweep directory: ``Store.open`` says)
        return sweep
    if "settings" not in old:
        return {k: v for k, v in sweep.items() if k != "settings"}
    before, now = same_sweep(old)["settings"], sweep["settings"]
    changed = sorted(c for c in before.keys() & now.keys() if before[c] != now[c])
    if changed:
        raise StoreVersionError(
            f"{out} holds cells of {', '.join(changed)} under other settings of the same "
            "name (a lever's value, a configuration registered again, changed since): use "
            "another --out (nothing was overwritten)"
        )
    return sweep


def _retryable(store: Store, groups: list[Group]) -> int:
    """The plan's stored cells whose failure is infrastructure's (``RETRYABLE``)."""
    return sum(
        r.get("failure_class") in RETRYABLE for g in groups for r in store.group_records(g.id)
    )


def _checked(suite: str, configs: list[str], *, seeds, endpoint, replay, **plan):
    """The sweep's endpoints (none on replay: the recorded ones) and seeds, its supervisors,
    plan (``plan``: first seed, horizon, conditions) and sampling settings checked before
    anything starts (a server, a recording, a store)."""
    specs = None if replay is not None else _as_specs(endpoint)
    seeds = default_seeds(suite) if seeds is None else seeds
    check_supervisors(configs)
    if replay is None:  # the plan, and the sampling each endpoint's groups ask for
        sweep_groups(suite, configs=configs, seeds=seeds, endpoints=specs, **plan)
    else:  # the plan (a replay's sampling was checked when it was recorded)
        suite_groups(suite, configs, seeds, **plan)
    return specs, seeds


def _start_ray(executor: str, *, address: str | None, workers: int | None) -> bool:
    """Ray connected before anything touches it (the limiter actors would start a cluster of
    their own); whether the endpoints' limiters must be actors: on any cluster but one this
    call starts on this machine (``address``, ``$RAY_ADDRESS`` or a Ray already connected may
    span machines, where file locks would not bound anything)."""
    if executor != "ray":
        return False
    from columna_gym.extras import require

    from .executors import init_ray

    ray = require("ray", "sweep")  # a missing extra: one line naming it
    started_here = not (address or os.environ.get("RAY_ADDRESS") or ray.is_initialized())
    init_ray(address=address, num_cpus=workers)
    return not started_here


def _execute(todo: list[Group], log: _Log, make: Callable[[], object], on_start) -> None:
    """Run the groups on the executor made by ``make()``, each committed as it finishes;
    what stopped the sweep early (Ctrl-C, SIGTERM as the CLI's SystemExit, an outage, an
    executor that could not start) is logged, then raised."""
    ex = None
    try:
        ex = make()
        # closed on any exit, so the workers stop even when a commit raises
        with contextlib.closing(ex.run(todo, on_start=on_start)) as outcomes:
            for group, result, error in outcomes:
                log.finish(group, result, error)
    except BaseException as exc:
        log.interrupted = _interruption(exc)
        raise
    finally:
        log.outages = list(getattr(getattr(ex, "watch", None), "outages", []))


def _plan(
    suite: str, *, configs: list[str], seeds: int, llm, first_seed: int, horizon_min, conditions
):
    """The sweep's groups (LLM configs once per endpoint of ``llm``, the runtime) and its
    identity (what its store was opened for; an LLM sweep's models too)."""
    configs = expand_configs(configs, list(llm.endpoints) if llm is not None else [])
    kw = {"horizon_min": horizon_min, "first_seed": first_seed, "conditions": conditions}
    groups = suite_groups(suite, configs, seeds, **kw)
    sweep = {"suite": suite, "configs": configs, "seeds": seeds}
    sweep["settings"] = {c: get_config(c).settings_digest for c in configs}
    if llm is not None:
        sweep["models"] = llm.identity()
    if conditions is not None:
        sweep["conditions"] = list(conditions)
    if horizon_min is not None:
        sweep["horizon_min"] = horizon_min
    if first_seed:
        sweep["first_seed"] = first_seed
    return groups, same_sweep(sweep)


def _canonical(name: str) -> str:
    try:
        return get_config(name).name
    except UnknownConfigError:  # a stored name this version no longer knows: as written
        return name


def same_sweep(sweep: dict) -> dict:
    """A sweep's identity as one spelling: its configurations by canonical name, once each,
    sorted (``C1_x1,C0``, ``C0,C1_x1,C0`` and ``X+gate:paper`` for ``X+gate`` plan the same
    groups), and no ``conditions`` where they are the suite's own. Stores are compared in it,
    their stored identity too, so a store written before reads as it always did."""
    out = dict(sweep)
    out["configs"] = sorted({_canonical(c) for c in sweep.get("configs", [])})
    if "settings" in sweep:
        out["settings"] = dict(sorted((_canonical(c), d) for c, d in sweep["settings"].items()))
    if tuple(out.get("conditions", ())) == SUITE_CONDITIONS.get(out["suite"], ("exact",)):
        out.pop("conditions")
    return out


def _todo(store: Store, groups: list[Group], *, retry_failed: bool):
    """The groups still to run, in the order they run, the ids of those skipped as done
    (``retry_failed``: a group whose records hold an infrastructure failure is not done), and
    the group files found corrupt (moved aside: their groups are among those to run)."""
    done, corrupt = store.scan()
    for path in corrupt:
        logging.getLogger("columna.sweep").warning(
            "%s is corrupt (truncated?): moved aside to %s.corrupt; its group runs again",
            path,
            path.name,
        )
    if retry_failed:
        done = {
            d
            for d in done
            if not any(r.get("failure_class") in RETRYABLE for r in store.group_records(d))
        }
    todo = paired_order([g for g in groups if g.id not in done])
    return todo, [g.id for g in groups if g.id in done], [str(p) for p in corrupt]


class _Log:
    """Commits each finished group, counts it into the result, logs the run at its end."""

    def __init__(self, store: Store, res: SweepResult, progress, *, n: int) -> None:
        self.store, self.res, self.progress, self.n = store, res, progress, n
        self.interrupted: str | None = None
        self.outages: list[dict] = []

    def finish(self, group: Group, result: dict | None, error: str | None) -> None:
        if result is None:  # killed (timeout) or crashed: every arm fails with the message
            records = [failed_record(c, message=error or "error") for c in group.cells()]
            result = {"records": records, "traj": {}}
        self.store.commit(group.id, result)
        res, recs = self.res, result["records"]
        res.ran.append(group.id)
        failed = sum(r["status"] != "done" for r in recs)
        retries = sum(int(r.get("llm_retries") or 0) for r in recs)
        res.failed_cells += failed
        res.llm_retries += retries
        res.llm_wait_s += sum(float(r.get("llm_wait_s") or 0.0) for r in recs)
        if self.progress:
            self.progress(group.id, len(res.ran), self.n, {"failed": failed, "retries": retries})

    def close(self, *, started: str, wall_s: float, executor: str, llm) -> None:
        self.res.wall_s = wall_s
        entry = {
            "started": started,
            "wall_s": wall_s,
            "ran": len(self.res.ran),
            "skipped": len(self.res.skipped),
            "failed_cells": self.res.failed_cells,
            "executor": executor,
            "endpoints": llm.manifest() if llm is not None else [],
            "outages": self.outages,
            "server_restarts": list(llm.restarts) if llm is not None else [],
        }
        if self.res.corrupt:
            entry["corrupt"] = self.res.corrupt
        if self.interrupted is not None:
            entry["interrupted"] = self.interrupted
        try:
            self.store.log_run(entry)
        except StoreWriteError:
            if self.interrupted != "StoreWriteError":  # else the first error is the one told
                raise
