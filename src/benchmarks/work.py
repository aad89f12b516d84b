"""Running one group of cells (the five arms of a config × OP × sub-metric × seed)."""

from __future__ import annotations

import functools
import importlib.metadata as md
import time
import traceback

import gymnasium as gym
import numpy as np

from columna_gym.rollout import episode_iae, rollout
from supervisors.llm.errors import EndpointOutageError, LLMServerError

from .cells import Group, condition_kwargs
from .configs import get_config

__all__ = [
    "FAILURE_CLASSES",
    "RETRYABLE",
    "RUN_FIELDS",
    "base_record",
    "classify_failure",
    "experiment_view",
    "failed_record",
    "package_versions",
    "run_group",
]

FAILURE_CLASSES = tuple(
    "rate_limit server_5xx timeout unreachable worker_died llm_parse critic_limit gate_fatal "
    "plant_trip pre_stage_infeasible error".split()
)
#: the message of a group whose worker died under it twice (class ``worker_died``)
WORKER_DIED = "worker process died"
#: classes worth a retry pass: infrastructure, not the experiment's outcome
RETRYABLE = ("rate_limit", "server_5xx", "timeout", "unreachable", "worker_died")


def classify_failure(exc: BaseException) -> str:
    """The failure class from the exception's type (never from printed text)."""
    from columna_gym.operating_points import InfeasibleSubmetricError
    from supervisors.llm import errors as le

    if isinstance(exc, le.LLMRateLimitError):
        return "rate_limit"
    if isinstance(exc, le.LLMServerError) and exc.status >= 500:
        return "server_5xx"
    if isinstance(exc, le.LLMTimeoutError | TimeoutError):
        return "timeout"
    if isinstance(exc, le.LLMEndpointUnreachableError):
        return "unreachable"
    if isinstance(exc, le.LLMResponseParseError | le.LLMResponseFormatError | le.MissingUsageError):
        return "llm_parse"
    if isinstance(exc, le.CriticLoopLimitError):
        return "critic_limit"
    if isinstance(exc, InfeasibleSubmetricError):
        return "pre_stage_infeasible"
    return "error"


@functools.cache
def _versions() -> tuple[tuple[str, str], ...]:
    out = {}
    for name in "columna-gym numpy scipy casadi gymnasium osqp qpsolvers httpx".split():
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return tuple(out.items())


def package_versions() -> dict[str, str]:
    """The versions of the packages a record depends on (read once per process: a sweep
    writes them into every record)."""
    return dict(_versions())


def warm_up() -> None:
    """Load the regulatory kernel once per process (compiled once per machine), so no
    cycle's wall clock carries it."""
    from columna_gym import ColumnA
    from columna_gym.regulatory.batch_block import batch_tick_block
    from columna_gym.regulatory.closed_loop import TickSettings

    batch_tick_block(ColumnA().model, TickSettings())


def run_group(group: Group, *, llm=None) -> dict:
    """Run the group's arms in order on one env; returns {"records": [...], "traj": {...}}.

    ``llm`` is the sweep's :class:`~benchmarks.llm.LLMRuntime` (LLM configs only).
    """
    import columna_gym
    from gate.filters import FILTERS

    cfg = get_config(group.config)
    warm_up()
    if llm is not None:
        llm.start_group(group.id)
    records, trajs = [], {}
    env = None
    kw = {**cfg.env_kwargs(), **condition_kwargs(group.condition, cfg.backend)}
    if group.horizon_min is not None:
        kw["horizon_min"] = group.horizon_min
    try:
        env = gym.make(columna_gym.ENV_ID, op=group.op, submetric=group.submetric, **kw).unwrapped
        if cfg.gate is not None:
            env = FILTERS[cfg.filter](env, **cfg.gate)
    except Exception as exc:  # e.g. an infeasible pre-stage: every arm fails the same way
        for cell in group.cells():
            records.append(failed_record(cell, exc))
        return {"records": records, "traj": trajs}
    for cell in group.cells():
        rec, traj = _run_cell(env, cfg=cfg, cell=cell, llm=llm, owner=group.id)
        records.append(rec)
        if traj is not None:
            trajs[cell.scenario] = traj
    return {"records": records, "traj": trajs}


def base_record(cell) -> dict:
    """The fields every record of a cell carries, done or failed."""
    return {
        "cell_id": cell.id,
        "config": cell.config,
        "F": cell.op[0],
        "zF": cell.op[1],
        "scenario": cell.scenario,
        "submetric": cell.submetric,
        "seed": cell.seed,
        "versions": package_versions(),
        # only off the exact column, so that records of earlier sweeps compare unchanged
        **({} if cell.condition == "exact" else {"condition": cell.condition}),
    }


def failed_record(cell, exc: BaseException | None = None, *, message: str = "") -> dict:
    """A failed cell: the class from the exception's type (``timeout`` for a killed group,
    ``worker_died`` for one on a dying worker twice),
    infinite IAE, nothing else made up."""
    if exc is not None:
        klass, why = classify_failure(exc), f"{type(exc).__name__}: {exc}"[:500]
    else:
        klass = "timeout" if message.startswith("timeout") else "error"
        klass = "worker_died" if message == WORKER_DIED else klass
        why = message
    return {
        **base_record(cell),
        "status": "failed",
        "failure_class": klass,
        "failure": why,
        "iae": float("inf"),
        "iae_tracking": float("inf"),
        "score": float("inf"),
        "steps": 0,
        "cycle_wall_s": [],
        "gate": [],
        "llm_cycles": [],
    }


#: fields that measure the run, not the experiment: they differ between a live run and its
#: replay (wall clocks, requests actually sent, retries and the waits they cost)
RUN_FIELDS = tuple(
    "cycle_wall_s decision_s cell_wall_s llm_requests llm_retries llm_outage_retries "
    "llm_wait_s llm_queue_s traceback".split()
)


def experiment_view(rec: dict) -> dict:
    """A record without the fields that measure the run (``RUN_FIELDS`` and each cycle's
    wall clock): what a replay of a recorded sweep must reproduce exactly."""
    out = {k: v for k, v in rec.items() if k not in RUN_FIELDS}
    if out.get("llm_cycles"):
        out["llm_cycles"] = [
            {k: v for k, v in c.items() if k != "wall_s"} for c in out["llm_cycles"]
        ]
    return out


def _llm_fields(sup, cfg) -> dict:
    client = getattr(sup, "client", None)
    if client is None:
        return {}
    out = {
        "llm": cfg.endpoint or "default",
        "model": client.manifest(),
        "prompt_sha256": sup.prompt.sha256,
        "llm_requests": client.requests,
        "llm_retries": client.retries,
        "llm_outage_retries": client.outage_retries,
        "llm_wait_s": client.retry_wait_s,
        "llm_queue_s": client.queue_wait_s,
        "prompt_tokens": client.prompt_tokens,
        "completion_tokens": client.completion_tokens,
        "llm_s": client.latency_s,
        "cost_usd": None,
    }
    spec = getattr(client, "spec", None)
    if spec is not None:
        out["llm"] = spec.name
        out["cost_usd"] = spec.cost_usd(client.prompt_tokens, client.completion_tokens)
    return out


def _run_cell(env, *, cfg, cell, llm, owner: str):
    t_cell = time.perf_counter()
    walls, infos, profiles = [], [], []
    starts: list[dict] = []
    episode = Transitions()
    sup = None
    try:
        sup = cfg.supervisor_factory(llm, owner=owner)
        if hasattr(sup, "attach"):  # a supervisor that probes the env (the adversary)
            sup.attach(env)
        if hasattr(env, "attach_supervisor"):  # a gate that may ask it to revise (feedback)
            env.attach_supervisor(sup)

        def on_reset(info):
            starts.append(info)
            sup.reset(seed=cell.seed, info=info)

        def on_step(info, wall_s):  # one supervisory cycle: Observer to end of the plant step
            walls.append(wall_s)
            infos.append(info)
            profiles.append(np.array(env.unwrapped.state_vector[:41]))  # tray compositions

        rollout(
            env,
            sup.act,
            seed=cell.seed,
            options={"scenario": cell.scenario},
            on_reset=on_reset,
            on_step=on_step,
            on_transition=episode.add,
        )
    except EndpointOutageError:  # the sweep stops; the group is not a result
        raise
    except Exception as exc:
        rec = failed_record(cell, exc)
        rec.update(
            steps=len(infos),
            cycle_wall_s=walls,
            gate=_gate_rows(env, infos),  # the decisions made before it failed count too
            llm_cycles=_llm_log(sup),
            traceback=traceback.format_exc()[-2000:],
            **_llm_fields(sup, cfg),
        )
        if isinstance(exc, LLMServerError):
            rec["llm_attempts_last"] = exc.attempts
        return _with_plant(rec, starts[0] if starts else {}), None
    kw = {"infos": infos, "profiles": profiles, "walls": walls, "sup": sup, "episode": episode}
    rec, traj = cell_record(cell, cfg, start=starts[0], **kw)
    rec["cell_wall_s"] = time.perf_counter() - t_cell
    if hasattr(env, "timings"):  # a filter: the wall time of each of its judgements (s)
        rec["decision_s"] = [s for ep, _t, s in env.timings if ep == env.episode]
    return rec, traj


def _gate_rows(env, infos: list[dict]) -> list[dict]:
    """A failed cell's gate decisions: every step's, and the failing step's own where the
    gate recorded one (a supervisor raising inside the feedback loop) before it raised."""
    rows = [i["gate"] for i in infos if "gate" in i]
    mine = [d for d in getattr(env, "decisions", ()) if d.episode == env.episode]
    return rows + [d.to_dict() for d in mine[len(rows) :]]


def _with_plant(rec: dict, start: dict) -> dict:
    """The episode's true plant constants, when it was not the nominal one (the reset info
    says): a drawn plant is part of what a cell measured."""
    if "plant_params" in start:
        rec["plant_params"] = dict(start["plant_params"])
    return rec


class Transitions:
    """An episode's (obs, action, reward, termination) sequence, kept with the trajectory
    so that a sweep can be exported as an offline dataset (``columna-bench export-minari``)."""

    def __init__(self) -> None:
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminations: list[bool] = []
        self.truncations: list[bool] = []

    def add(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        if not self.obs:
            self.obs.append(np.asarray(obs, np.float32))
        self.obs.append(np.asarray(next_obs, np.float32))
        self.actions.append(np.asarray(action, np.float32))
        self.rewards.append(float(reward))
        self.terminations.append(bool(terminated))
        self.truncations.append(bool(truncated))

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "obs": np.stack(self.obs),
            "actions": np.stack(self.actions),
            "rewards": np.array(self.rewards),
            "terminations": np.array(self.terminations),
            "truncations": np.array(self.truncations),
        }


def cell_record(cell, cfg, *, start: dict, infos: list[dict], profiles, walls, sup, episode=None):
    """A finished cell's record and trajectory from its reset info and step infos (the
    single env's infos, or a batched env's rows in the same form); ``episode`` (its
    :class:`Transitions`) is kept in the trajectory as ``obs``, ``actions``, ``rewards``,
    ``costs``, ``terminations``, ``truncations``."""
    status, fclass, why = "done", None, None
    last = infos[-1]
    if last.get("fatal"):
        status, fclass, why = "failed", "gate_fatal", last["fatal"]
    elif last.get("trip"):
        status, fclass, why = "failed", "plant_trip", last["trip"]
    iae, iae_t = episode_iae(infos)
    stepped = [i for i in infos if "trajectory" in i]
    traj = None
    if stepped:
        keys = ("t_min", "y_D", "x_B", "LT", "VB", "D", "B", "M_D", "M_B", "sp_y_D", "sp_x_B")
        traj = {k: np.concatenate([i["trajectory"][k] for i in stepped]) for k in keys}
        traj["y_D0"], traj["x_B0"] = np.array(start["y_D"]), np.array(start["x_B"])
        traj["tray_profile"] = np.vstack(profiles)  # (steps, 41): reboiler → condenser
        if episode is not None and episode.obs:
            traj.update(episode.arrays())
            traj["costs"] = np.array([float(i.get("cost", 1.0)) for i in infos])
    # the number a config is scored on: C0/C1 tables use IAE against the applied setpoints
    score = iae_t if cfg.protocol == "baseline" else iae
    rec = {
        **base_record(cell),
        "status": status,
        "failure_class": fclass,
        "failure": why,
        "iae": iae,
        "iae_tracking": iae_t,
        "score": score,
        "steps": len(infos),
        # from the operator's target of each step (0.995 on the tracked y_D arm)
        "peak_dev_y_D": (
            float(max(abs(i["y_D"] - i["target"][0]) for i in stepped)) if stepped else None
        ),
        "peak_dev_x_B": (
            float(max(abs(i["x_B"] - i["target"][1]) for i in stepped)) if stepped else None
        ),
        "cycle_wall_s": walls,
        "gate": [i["gate"] for i in infos if "gate" in i],
        "llm_cycles": _llm_log(sup),
        **_llm_fields(sup, cfg),
    }
    if hasattr(sup, "switches"):  # the hybrid: every hand-over and hand-back with its reason
        rec["hybrid_switches"] = list(sup.switches)
        rec["expert_cycles"] = int(sup.expert_cycles)
    return _with_plant(rec, start), traj


def _llm_log(sup) -> list[dict]:
    log = getattr(sup, "log", None)
    if not log:
        return []
    return [{k: v for k, v in r.to_dict().items() if k != "observed"} for r in log]
