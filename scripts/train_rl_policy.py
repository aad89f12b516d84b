"""Train the RL comparators and copy them into the package.

    python scripts/train_rl_policy.py --constraint lagrangian --seeds 0 1 2   # config RL
    python scripts/train_rl_policy.py --steps 300000 --seeds 0                # RL_unconstrained

The constraint-aware policies (PPO-Lagrangian on the env's constraint cost) train on
operating points drawn from the continuous envelope away from the 16 grid points
(``training_ops``), so the grid is held out for evaluation; one policy per seed. Writes
results/rl[_lagrangian]/seed<s>/{model.zip, train_log.json, learning_curve.png} and copies
each model and log into src/supervisors/data/.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from supervisors.rl import SHIPPED_POLICIES, SHIPPED_POLICY, RLTrainSettings, train, training_ops


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    ap.add_argument("--constraint", default="none", choices=["none", "lagrangian"])
    ap.add_argument("--cost-limit", type=float, default=0.1, help="mean cost per step")
    ap.add_argument("--lagrange-lr", type=float, default=0.05)
    ap.add_argument("--train-ops", type=int, default=12, help="off-grid training OPs")
    ap.add_argument("--shielded", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-ship", action="store_true", help="do not copy into the package")
    a = ap.parse_args()
    lag = a.constraint == "lagrangian"
    root = Path(a.out or ("results/rl_lagrangian" if lag else "results/rl"))
    for seed in a.seeds:
        extra = {}
        if lag or a.shielded:  # the held-out protocol: train off the grid
            extra["ops"] = training_ops(a.train_ops, seed=seed)
        if lag:
            extra |= {
                "constraint": "lagrangian",
                "cost_limit": a.cost_limit,
                "lagrange_lr": a.lagrange_lr,
            }
        s = RLTrainSettings(
            algo=a.algo, total_steps=a.steps, seed=seed, shielded=a.shielded, **extra
        )
        out = root / f"seed{seed}"
        log = train(s, out)
        last = log["evaluations"][-1]["mean_reward"] if log["evaluations"] else float("nan")
        print(
            f"seed {seed}: {a.steps} steps in {log['wall_s']:.0f} s "
            f"({log['steps_per_s']:.0f} steps/s); last evaluation mean reward {last:.4f}",
            flush=True,
        )
        if a.no_ship:
            continue
        dest = SHIPPED_POLICIES[seed] if lag else SHIPPED_POLICY
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(out / "model.zip", dest)
        log["command"] = f"python scripts/train_rl_policy.py --steps {a.steps} --seeds {seed}" + (
            f" --constraint lagrangian --cost-limit {a.cost_limit}" if lag else ""
        )
        dest.with_suffix(".json").write_text(json.dumps(log, indent=1, default=list))
        print(f"shipped {dest}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
