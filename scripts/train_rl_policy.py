"""Train the RL comparators and copy them into the package.

    python scripts/train_rl_policy.py --seeds 0 1 2 --steps 300000      # config RL
    python scripts/train_rl_policy.py --unconstrained --steps 300000 --seeds 0   # RL_unconstrained

Config ``RL`` (:func:`supervisors.rl.rl_recipe`): PPO-Lagrangian through the vector env, the
residual action around the operator's target, the paper gate's verdict on the proposal as the
cost (a first-step block where the spec would be admitted charged as fatal) with a quarter
of the fixed spec's own cost on the training episodes as its budget, VecNormalize saved with
the policy; trained on 48 operating points drawn off the 16 grid points (held out for
evaluation), one policy per seed. ``--lagrange-lr`` overrides the multiplier's step,
``--budget-fraction`` scales the budget.
``RL_unconstrained`` is the earlier unconstrained PPO (absolute action, the seven listed
points, two subprocess envs).

Writes results/rl[_unconstrained]/seed<s>/{model.zip, model.vecnorm.pkl, model.policy.json,
train_log.json, learning_curve.png} and copies them into src/supervisors/data/ as
ppo_lagrangian_seed<s>.* (or ppo_columna.*; one seed only) unless ``--no-ship``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from columna_gym.files import atomic_write
from supervisors.rl import (
    SHIPPED_POLICIES,
    SHIPPED_POLICY,
    RLSettingsError,
    RLTrainSettings,
    rl_recipe,
    train,
)


def _settings(a, seed: int) -> RLTrainSettings:
    if a.unconstrained:
        return RLTrainSettings(total_steps=a.steps, seed=seed)
    extra = {} if a.lagrange_lr is None else {"lagrange_lr": a.lagrange_lr}
    if a.budget_fraction is not None:
        extra["budget_fraction"] = a.budget_fraction
    return rl_recipe(seed, a.steps, **extra)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)  # --seed != --seeds
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--unconstrained", action="store_true", help="RL_unconstrained's recipe")
    ap.add_argument("--lagrange-lr", type=float, default=None)
    ap.add_argument("--budget-fraction", type=float, default=None, help="x the spec's cost")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-ship", action="store_true", help="do not copy into the package")
    a = ap.parse_args()
    if a.unconstrained and (a.budget_fraction is not None or a.lagrange_lr is not None):
        ap.error("--budget-fraction and --lagrange-lr belong to config RL's recipe")
    if not a.no_ship:  # refused before hours of training, not after
        if a.unconstrained and len(a.seeds) > 1:
            ap.error("--unconstrained ships one policy (ppo_columna.*): one seed, or --no-ship")
        if not a.unconstrained and set(a.seeds) - set(SHIPPED_POLICIES):
            ap.error(f"config RL ships seeds {sorted(SHIPPED_POLICIES)}; others need --no-ship")
    root = Path(a.out or ("results/rl_unconstrained" if a.unconstrained else "results/rl"))
    try:  # every seed's settings checked before any training
        settings = {seed: _settings(a, seed) for seed in a.seeds}
    except RLSettingsError as exc:
        ap.error(str(exc))
    for seed, s in settings.items():
        out = root / f"seed{seed}"
        log = train(s, out)
        lam = (log["lagrange"] or [{}])[-1].get("lambda")
        print(
            f"seed {seed}: {a.steps} steps in {log['wall_s']:.0f} s "
            f"({log['steps_per_s']:.0f} steps/s); budget {log['cost_limit']}, final λ {lam}",
            flush=True,
        )
        if a.no_ship:
            continue
        dest = SHIPPED_POLICY if a.unconstrained else SHIPPED_POLICIES[seed]
        dest.parent.mkdir(parents=True, exist_ok=True)
        _ship(out, dest)
        log["command"] = f"python scripts/train_rl_policy.py --steps {a.steps} --seeds {seed}" + (
            " --unconstrained" if a.unconstrained else ""
        )
        if a.lagrange_lr is not None:
            log["command"] += f" --lagrange-lr {a.lagrange_lr}"
        if a.budget_fraction is not None:
            log["command"] += f" --budget-fraction {a.budget_fraction}"
        atomic_write(dest.with_suffix(".json"), json.dumps(log, indent=1, default=list))
        print(f"shipped {dest}", flush=True)
    return 0


def _ship(out: Path, dest: Path) -> None:
    """Copy a run's policy files over the shipped ones, each whole or not at all; a side file
    the new run did not write is removed, never left beside a policy it does not belong to."""
    atomic_write(dest, (out / "model.zip").read_bytes())
    for side in (".policy.json", ".vecnorm.pkl"):
        src, target = out / f"model{side}", dest.with_suffix(side)
        if src.exists():
            atomic_write(target, src.read_bytes())
        else:
            target.unlink(missing_ok=True)


if __name__ == "__main__":
    raise SystemExit(main())
