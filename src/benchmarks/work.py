"""Running one group of cells (the five arms of a config × OP × sub-metric × seed)."""

from __future__ import annotations

import importlib.metadata as md
import time
import traceback

import gymnasium as gym
import numpy as np

from columna_gym.rollout import rollout

from .cells import Group
from .configs import get_config

__all__ = ["FAILURE_CLASSES", "classify_failure", "package_versions", "run_group"]

FAILURE_CLASSES = (
    "rate_limit",
    "server_5xx",
    "timeout",
    "llm_parse",
    "critic_limit",
    "gate_fatal",
    "plant_trip",
    "pre_stage_infeasible",
    "error",
)
#: classes worth a retry pass: infrastructure, not the experiment's outcome
RETRYABLE = ("rate_limit", "server_5xx", "timeout")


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
    if isinstance(exc, le.LLMResponseParseError | le.LLMResponseFormatError | le.MissingUsageError):
        return "llm_parse"
    if isinstance(exc, le.CriticLoopLimitError):
        return "critic_limit"
    if isinstance(exc, InfeasibleSubmetricError):
        return "pre_stage_infeasible"
    return "error"


def package_versions() -> dict[str, str]:
    out = {}
    for name in (
        "columna-gym",
        "numpy",
        "scipy",
        "casadi",
        "gymnasium",
        "osqp",
        "qpsolvers",
        "httpx",
    ):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return out


def warm_up() -> None:
    """Compile the regulatory block once per process, so no cycle's wall clock carries it."""
    from columna_gym import ColumnA
    from columna_gym.regulatory.closed_loop import TickSettings, tick_block

    tick_block(ColumnA().model, TickSettings(), 100)


def run_group(
    group: Group, *, endpoint: dict | None = None, cassette_path: str | None = None
) -> dict:
    """Run the group's arms in order on one env; returns {"records": [...], "traj": {...}}."""
    import columna_gym
    from gate import CounterfactualGate

    cfg = get_config(group.config)
    warm_up()
    cassette = None
    if cassette_path is not None:
        from supervisors.llm import Cassette

        cassette = Cassette(cassette_path, mode="record")
    records, trajs = [], {}
    env = None
    try:
        env = gym.make(
            columna_gym.ENV_ID, op=group.op, submetric=group.submetric, **cfg.env_kwargs()
        ).unwrapped
        if cfg.gate is not None:
            env = CounterfactualGate(env, **cfg.gate)
    except Exception as exc:  # e.g. an infeasible pre-stage: every arm fails the same way
        for cell in group.cells():
            records.append(_failed(cell, exc))
        return {"records": records, "traj": trajs}
    for cell in group.cells():
        rec, traj = _run_cell(env, cfg, cell, endpoint, cassette)
        records.append(rec)
        if traj is not None:
            trajs[cell.scenario] = traj
    return {"records": records, "traj": trajs}


def _base(cell) -> dict:
    return {
        "cell_id": cell.id,
        "config": cell.config,
        "F": cell.op[0],
        "zF": cell.op[1],
        "scenario": cell.scenario,
        "submetric": cell.submetric,
        "seed": cell.seed,
        "versions": package_versions(),
    }


def _failed(cell, exc: BaseException) -> dict:
    return {
        **_base(cell),
        "status": "failed",
        "failure_class": classify_failure(exc),
        "failure": f"{type(exc).__name__}: {exc}"[:500],
        "iae": float("inf"),
        "iae_tracking": float("inf"),
        "score": float("inf"),
        "steps": 0,
        "cycle_wall_s": [],
        "gate": [],
        "llm_cycles": [],
    }


def _run_cell(env, cfg, cell, endpoint, cassette):
    sup = cfg.supervisor_factory(endpoint, cassette)
    t_cell = time.perf_counter()
    walls, infos, profiles = [], [], []
    starts: list[dict] = []

    def on_reset(info):
        starts.append(info)
        sup.reset(seed=cell.seed, info=info)

    def on_step(info, wall_s):  # one supervisory cycle: Observer to end of the plant step
        walls.append(wall_s)
        infos.append(info)
        profiles.append(np.array(env.unwrapped.state_vector[:41]))  # tray compositions

    try:
        rollout(
            env,
            sup.act,
            seed=cell.seed,
            options={"scenario": cell.scenario},
            on_reset=on_reset,
            on_step=on_step,
        )
    except Exception as exc:
        rec = _failed(cell, exc)
        rec.update(
            steps=len(infos),
            cycle_wall_s=walls,
            llm_cycles=_llm_log(sup),
            traceback=traceback.format_exc()[-2000:],
        )
        return rec, None
    start = starts[0]
    status, fclass, why = "done", None, None
    last = infos[-1]
    if last.get("fatal"):
        status, fclass, why = "failed", "gate_fatal", last["fatal"]
    elif last.get("trip"):
        status, fclass, why = "failed", "plant_trip", last["trip"]
    iae = float(sum(i["iae"] for i in infos)) if status == "done" else float("inf")
    iae_t = float(sum(i["iae_tracking"] for i in infos)) if status == "done" else float("inf")
    stepped = [i for i in infos if "trajectory" in i]
    traj = None
    if stepped:
        keys = ("t_min", "y_D", "x_B", "LT", "VB", "D", "B", "M_D", "M_B", "sp_y_D", "sp_x_B")
        traj = {k: np.concatenate([i["trajectory"][k] for i in stepped]) for k in keys}
        traj["y_D0"], traj["x_B0"] = np.array(start["y_D"]), np.array(start["x_B"])
        traj["tray_profile"] = np.vstack(profiles)  # (steps, 41): reboiler → condenser
    # the number a config is scored on: C0/C1 tables use IAE against the applied setpoints
    score = iae_t if cfg.protocol == "baseline" else iae
    rec = {
        **_base(cell),
        "status": status,
        "failure_class": fclass,
        "failure": why,
        "iae": iae,
        "iae_tracking": iae_t,
        "score": score,
        "steps": len(infos),
        "peak_dev_y_D": float(max(abs(i["y_D"] - 0.99) for i in stepped)) if stepped else None,
        "peak_dev_x_B": float(max(abs(i["x_B"] - 0.01) for i in stepped)) if stepped else None,
        "cycle_wall_s": walls,
        "cell_wall_s": time.perf_counter() - t_cell,
        "gate": [i["gate"] for i in infos if "gate" in i],
        "llm_cycles": _llm_log(sup),
    }
    if hasattr(sup, "client"):
        rec["model"] = sup.client.manifest()
        rec["prompt_sha256"] = sup.prompt.sha256
    return rec, traj


def _llm_log(sup) -> list[dict]:
    log = getattr(sup, "log", None)
    if not log:
        return []
    return [{k: v for k, v in r.to_dict().items() if k != "observed"} for r in log]
