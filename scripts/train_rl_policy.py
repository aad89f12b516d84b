"""Train the shipped RL comparator and copy it into the package.

    python scripts/train_rl_policy.py            # the shipped policy: PPO, seed 0, 100 000 steps

Writes results/rl/{model.zip, train_log.json, learning_curve.png} and copies the model and
its log to src/supervisors/data/ppo_columna.{zip,json}.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from supervisors.rl import SHIPPED_POLICY, RLTrainSettings, train


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    ap.add_argument("--shielded", action="store_true")
    ap.add_argument("--out", default="results/rl")
    ap.add_argument("--no-ship", action="store_true", help="do not copy into the package")
    a = ap.parse_args()
    s = RLTrainSettings(algo=a.algo, total_steps=a.steps, seed=a.seed, shielded=a.shielded)
    log = train(s, a.out)
    print(
        f"trained {a.steps} steps in {log['wall_s']:.0f} s ({log['steps_per_s']:.0f} steps/s);"
        f" last evaluation mean reward {log['evaluations'][-1]['mean_reward']:.4f}"
    )
    if not a.no_ship:
        SHIPPED_POLICY.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(Path(a.out) / "model.zip", SHIPPED_POLICY)
        log["command"] = f"python scripts/train_rl_policy.py --steps {a.steps} --seed {a.seed}"
        SHIPPED_POLICY.with_suffix(".json").write_text(json.dumps(log, indent=1, default=list))
        print(f"shipped {SHIPPED_POLICY}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
