"""Batchable configurations swept on the native vector env: one batched env per batch of
groups, each group a row that runs its arms in order (as ``run_group`` does on one env). The
batches are jobs of :class:`~benchmarks.executors.BatchedPool`, which reruns the groups of a
batch that raises or overruns one by one.

Records are the single path's (``work.cell_record`` on the same infos; equal to it to the
env's own equality, ``tests/test_vector_env.py``), with ``batch_size`` added and each
cycle's wall time the batched step's divided by the rows it advanced. A supervisor that probes
the env it supervises (``attach``: the adversary) is attached to its row (the row's filter,
or the row as a single env); one with ``act_rows`` (the adversary) proposes for all live rows
in one call.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping

import numpy as np

from columna_gym.columns import info_value

from .cells import CONDITIONS, Group, condition_kwargs
from .configs import Config, get_config
from .work import Transitions, cell_record, failed_record

__all__ = ["VECTOR_CONDITIONS", "batchable", "batches", "run_batch"]

#: the conditions the batches run on: all of them (a vector row is the single env with
#: analyzers and drawn plants too); the batches pass each condition's env arguments
VECTOR_CONDITIONS = CONDITIONS


def batchable(group: Group) -> bool:
    """Whether a group may share a vector env: its configuration is batchable
    (``Config.batchable``) and the vector env runs its condition."""
    return get_config(group.config).batchable and group.condition in VECTOR_CONDITIONS


def batches(groups: list[Group], *, max_rows: int = 64) -> Iterator[list[Group]]:
    """Groups that can share one vector env (same config, horizon, arms and condition),
    ≤ max_rows."""
    by: dict[tuple, list[Group]] = {}
    for g in groups:
        by.setdefault((g.config, g.horizon_min, g.scenarios, g.condition), []).append(g)
    for gs in by.values():
        for k in range(0, len(gs), max_rows):
            yield gs[k : k + max_rows]


class _Row(Mapping):
    """Row i of a batched info as the single env's info dict (built on access)."""

    def __init__(self, info: dict, i: int, *, t_start: float, dt_min: float):
        self._info, self._i, self._t0 = info, i, t_start
        self._dt = dt_min
        self._cache: dict = {}

    def __getitem__(self, key):
        if key in self._cache:
            return self._cache[key]
        mask = self._info.get(f"_{key}") if isinstance(key, str) else None
        if mask is None or not mask[self._i]:
            raise KeyError(key)
        v = self._cache[key] = self._convert(key, self._info[key][self._i])
        return v

    def _convert(self, key, v):
        return info_value(key, v, t0=self._t0, dt_min=self._dt)

    def _keys(self) -> list[str]:
        return [k for k in self._info if not k.startswith("_") and self._info[f"_{k}"][self._i]]

    def __iter__(self):
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())


def run_batch(groups: list[Group]) -> list[tuple[Group, dict]]:
    """Run the groups (one config) on one vector env; (group, {"records", "traj"}) each."""
    from columna_gym import ColumnA
    from columna_gym.operating_points import start_state

    cfg = get_config(groups[0].config)
    col = ColumnA()
    out: list[tuple[Group, dict]] = []
    rows: list[Group] = []
    for g in groups:  # a group whose start cannot be built fails as the single path fails it
        try:
            start_state(col, g.op, g.submetric)
            rows.append(g)
        except Exception as exc:
            out.append((g, {"records": [failed_record(c, exc) for c in g.cells()], "traj": {}}))
    if not rows:
        return out
    results = {g.id: {"records": [], "traj": {}} for g in rows}
    env = _make_env(cfg, rows=rows, col=col)
    sups = [cfg.supervisor_factory() for _ in rows]
    for i, sup in enumerate(sups):
        if hasattr(sup, "attach"):  # a supervisor that probes its row (the adversary)
            sup.attach(env.gates[i] if cfg.gate is not None else env.unwrapped.row_envs[i])
    for k, arm in enumerate(rows[0].scenarios):
        cells = [g.cells()[k] for g in rows]
        recs = _run_arm(env, cfg=cfg, cells=cells, sups=sups)
        for g, (rec, traj) in zip(rows, recs, strict=True):
            results[g.id]["records"].append(rec)
            if traj is not None:
                results[g.id]["traj"][arm] = traj
    env.close()
    out += [(g, results[g.id]) for g in rows]
    return out


def _make_env(cfg: Config, *, rows: list[Group], col):
    from gymnasium.vector import AutoresetMode

    from columna_gym.vector import ColumnAVectorEnv

    kw = {**cfg.env_kwargs(), **condition_kwargs(rows[0].condition, cfg.backend)}
    if rows[0].horizon_min is not None:
        kw["horizon_min"] = rows[0].horizon_min
    env = ColumnAVectorEnv(len(rows), autoreset_mode=AutoresetMode.DISABLED, column=col, **kw)
    if cfg.gate is not None:
        from gate import BatchedCounterfactualGate
        from gate.filters import FILTERS

        env = BatchedCounterfactualGate(env, filter_cls=FILTERS[cfg.filter], **cfg.gate)
    return env


def _run_arm(env, *, cfg: Config, cells, sups) -> list[tuple[dict, dict | None]]:
    n = len(cells)
    venv = env.unwrapped
    t_cell = time.perf_counter()
    obs, info = env.reset(
        seed=[c.seed for c in cells],
        options={
            "op": [c.op for c in cells],
            "submetric": [c.submetric for c in cells],
            "scenario": cells[0].scenario,
        },
    )
    dt = venv.tick.dt_min
    starts = [dict(_Row(info, i, t_start=0.0, dt_min=dt)) for i in range(n)]
    row_info = [starts[i] for i in range(n)]
    for sup, c, st in zip(sups, cells, starts, strict=True):
        sup.reset(seed=c.seed, info=st)
    infos: list[list[dict]] = [[] for _ in range(n)]
    episodes = [Transitions() for _ in range(n)]
    profiles: list[list[np.ndarray]] = [[] for _ in range(n)]
    walls: list[list[float]] = [[] for _ in range(n)]
    alive = np.ones(n, bool)
    while alive.any():
        t0 = time.perf_counter()
        acts = np.zeros((n, 2), np.float32)
        live = np.flatnonzero(alive)
        act_rows = getattr(type(sups[0]), "act_rows", None)
        if act_rows is not None:  # a supervisor that searches all its rows at once
            acts[live] = act_rows([sups[i] for i in live], obs[live], [row_info[i] for i in live])
        else:
            for i in live:
                acts[i] = sups[i].act(obs[i], row_info[i])
        t_before = venv.t_min.copy()
        prev = obs.copy()
        obs, rew, term, trunc, info = env.step(acts, active=alive)
        wall = (time.perf_counter() - t0) / max(1, int(alive.sum()))
        x = venv.state_vectors
        for i in np.flatnonzero(alive):
            r = _Row(info, i, t_start=float(t_before[i]), dt_min=dt)  # lazy
            infos[i].append(r)
            row_info[i] = r
            walls[i].append(wall)
            profiles[i].append(np.array(x[i, :41]))
            episodes[i].add(prev[i], acts[i], rew[i], obs[i], term[i], trunc[i])
        alive &= ~(term | trunc)
    out = []
    for i, c in enumerate(cells):
        kw = {"infos": infos[i], "profiles": profiles[i], "walls": walls[i], "sup": sups[i]}
        rec, traj = cell_record(c, cfg, start=starts[i], episode=episodes[i], **kw)
        rec["batch_size"] = n
        rec["cell_wall_s"] = (time.perf_counter() - t_cell) / n
        out.append((rec, traj))
    return out
