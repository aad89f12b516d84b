"""The RL campaign of docs/rl.md: four variants trained through the vector env (seed 0).

    python scripts/rl_campaign/train.py [lag_c0.1 lag_c0.3 unconstrained shield]

Writes results/rl_campaign/<variant>/{model.zip, train_log.json, learning_curve.png}.
"""

import sys
from pathlib import Path

from supervisors.rl import RLTrainSettings, train, training_ops

ROOT = Path("results/rl_campaign")
variants = {
    "lag_c0.1": dict(constraint="lagrangian", cost_limit=0.1, total_steps=400_000),
    "lag_c0.3": dict(constraint="lagrangian", cost_limit=0.3, total_steps=400_000),
    "unconstrained": dict(total_steps=400_000),
    "shield": dict(shielded=True, total_steps=150_000),
}
which = sys.argv[1:] or list(variants)
if unknown := [w for w in which if w not in variants]:
    sys.exit(f"{__doc__}\nunknown variant(s) {unknown}; valid: {', '.join(variants)}")
for name in which:
    v = variants[name]
    s = RLTrainSettings(
        seed=0,
        n_envs=64,
        vec="batched",
        ops=training_ops(12, seed=0),
        eval_every=10**9,
        algo_kwargs={"n_steps": 32, "batch_size": 256},
        **v,
    )
    log = train(s, ROOT / name)
    print(
        name,
        "wall",
        round(log["wall_s"]),
        "steps/s",
        round(log["steps_per_s"]),
        "lambda",
        (log["lagrange"] or [{}])[-1].get("lambda"),
        "blocks",
        sum(log["gate_blocks_per_env"]) if log["gate_blocks_per_env"] else None,
        flush=True,
    )
