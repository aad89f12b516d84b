"""A sweep's episodes as a Minari dataset (offline RL): ``columna-bench export-minari``.

Every finished cell's episode (kept by the sweep with its trajectory: observations, the
actions the env received, rewards, the constraint cost, terminations and truncations)
becomes one Minari episode, stored as Apache Arrow; ``infos["cost"]`` ((steps + 1, 1))
carries the constraint cost of each step (the first entry belongs to the reset and is 0).
Cells that never stepped (a run-fatal first cycle, an infeasible start) have no episode and
are counted as skipped. Behind a filter the env is the filtered one: an action is the
supervisor's proposal, and the setpoint the plant ran (the filter's substitute where it
blocked) is the next observation's ``sp_y_D``, ``sp_x_B``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cells import group_id_of
from .store import Store

__all__ = ["export_minari"]


def export_minari(
    root: str | Path,
    dataset_id: str,
    *,
    configs: list[str] | None = None,
    description: str | None = None,
) -> dict:
    """Write the Minari dataset ``dataset_id`` (``namespace/name-vN``) from the sweep in
    ``root``; returns {"episodes", "skipped", "dataset_id"}. Needs the ``offline`` extra."""
    import gymnasium as gym

    import columna_gym
    from columna_gym.extras import require

    minari = require("minari", "offline")
    from minari.data_collector import EpisodeBuffer

    store = Store(root)
    wanted = set(configs) if configs else None
    buffers, skipped, names = [], 0, set()
    for rec in store.records():
        if wanted and rec["config"] not in wanted:
            continue
        try:
            arm = store.trajectory(group_id_of(rec), rec["scenario"])
        except FileNotFoundError:
            arm = {}
        if "obs" not in arm:
            skipped += 1
            continue
        names.add(rec["config"])
        buffers.append(
            EpisodeBuffer(
                id=len(buffers),
                seed=int(rec["seed"]),
                observations=np.asarray(arm["obs"], np.float32),
                actions=np.asarray(arm["actions"], np.float32),
                rewards=[float(r) for r in arm["rewards"]],
                terminations=[bool(t) for t in arm["terminations"]],
                truncations=[bool(t) for t in arm["truncations"]],
                # Minari keeps an info per observation (the reset's cost is 0); a column,
                # since minari 0.5.4's Arrow reader cannot restore a scalar info's shape
                infos={"cost": np.r_[0.0, np.asarray(arm["costs"], float)][:, None]},
            )
        )
    if not buffers:
        raise ValueError(
            f"{root}: no episodes to export (a sweep written before episodes were kept?)"
        )
    env = gym.make(columna_gym.ENV_ID)
    minari.create_dataset_from_buffers(
        dataset_id=dataset_id,
        buffer=buffers,
        action_space=env.action_space,
        observation_space=env.observation_space,
        algorithm_name=", ".join(sorted(names)),
        data_format="arrow",  # Apache Arrow (pyarrow) rather than HDF5
        description=description
        or f"columna-gym sweep {Path(root).name}: configs {', '.join(sorted(names))}",
    )
    env.close()
    return {"episodes": len(buffers), "skipped": skipped, "dataset_id": dataset_id}
