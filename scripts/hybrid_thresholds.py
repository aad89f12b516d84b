"""Calibrate the hybrid's regime detector on the 12 off-grid training points only.

    python scripts/hybrid_thresholds.py [--out PATH]
    # default PATH: the shipped src/supervisors/data/hybrid_thresholds.json

The population is where the fixed spec over the MPC is the reference: disturbance-rejection
episodes (on-spec pre-stage, every arm of the agent protocol) at the training points, the
spec held. Along them the detector's measures (drift, cond(G_mv) at the steady state of the
current feed and applied MVs; the offset from target) are recorded each cycle; the
thresholds are 1.25 x their largest values, so that the detector stays quiet wherever the
MPC is known to do the job. The natural (off-spec) starts of the same points are listed for
the start-offset threshold. The evaluation grid is never touched.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from columna_gym.env import ColumnAEnv
from columna_gym.files import atomic_write
from columna_gym.model import IDX_XB, IDX_YD
from columna_gym.operating_points import compute_operating_point
from columna_gym.scenarios import AGENT_ARMS
from columna_gym.spec import SPEC
from supervisors.hybrid import obs_measures, target_offset
from supervisors.rl import training_ops

OUT = (
    Path(__file__).resolve().parents[1] / "src" / "supervisors" / "data" / "hybrid_thresholds.json"
)
MARGIN = 1.25


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="where to write (default: shipped)")
    out = ap.parse_args().out
    from columna_gym import ColumnA

    col = ColumnA()
    p = col.params
    drift, cond, offset, starts = [], [], [], []
    for F, zF in training_ops(12, seed=0):
        opt = compute_operating_point(col, F, zF)
        x = opt.natural_state
        starts.append(float(abs(x[IDX_YD] - SPEC[0]) + abs(x[IDX_XB] - SPEC[1])))
        if not opt.has_pre_stage:
            continue
        for arm in AGENT_ARMS:
            env = ColumnAEnv(op=(F, zF), scenario=arm, submetric="disturbance_rejection")
            obs, info = env.reset(seed=0)
            done = False
            while not done:
                d, c = obs_measures(obs)
                tgt = info.get("next_target", info.get("target"))
                drift.append(d)
                cond.append(c)
                offset.append(target_offset(obs, info))
                obs, _, term, trunc, info = env.step(np.asarray(tgt, np.float32))
                done = term or trunc
    table = {
        "population": "DR episodes, spec held, every agent arm, training_ops(12, seed=0)",
        "cycles": len(drift),
        "max_drift": max(drift),
        "max_cond": max(cond),
        "max_offset": max(offset),
        "natural_start_offsets": sorted(starts),
        "margin": MARGIN,
        "drift_threshold": round(MARGIN * max(drift), 4),
        "cond_threshold": round(MARGIN * max(cond), 1),
        "offset_band": round(MARGIN * max(offset), 5),
        "nominal_MVs": [p.L0, p.V0],
    }
    atomic_write(out, json.dumps(table, indent=1))
    print(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
