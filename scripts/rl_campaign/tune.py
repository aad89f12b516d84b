"""The small tuning grid of docs/rl.md, on the training OPs only (docs/rl.md says where a
choice was made on the held-out grid).

    python scripts/rl_campaign/tune.py [NAME ...]        # default: every variant not yet done

Each variant trains PPO-Lagrangian (residual action, the gate-verdict cost) for ``STEPS``
steps at seed 0, then runs its deterministic policy and the fixed spec on the same fresh
training episodes (the batched env at seed 100, 64 columns × 60 steps = 3 840 steps, 320
episodes: other draws of the variant's training OPs) and scores it: mean IAE per step and
mean cost per step, per sub-metric, against the spec's on the same OPs. The first round's
variants are the recipe of then (12 OPs, the budget all of the spec's cost, no first-step
charge); the second round's name what they add. Writes results/rl_tune/<name>/ and
results/rl_tune.json.
"""

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from supervisors.rl import RLSupervisor, RLTrainSettings, rl_recipe, spec_cost, train, training_ops

torch.set_num_threads(1)
ROOT = Path("results/rl_tune")
STEPS = 50_000
# the first round's starting point: the recipe of then (12 OPs, the spec's full cost as the
# budget, no first-step charge) at an exploration std of e^−1 (its choice was "std-2")
BASE = rl_recipe(
    0,
    STEPS,
    ops=training_ops(12, seed=0),
    fatal_first_block=False,
    budget_fraction=1.0,
    policy_kwargs={"net_arch": [64, 64], "log_std_init": -1.0},
)


def variant(**kw) -> RLTrainSettings:
    ak = {**BASE.algo_kwargs, **kw.pop("algo", {})}
    pk = {**BASE.policy_kwargs, **kw.pop("policy", {})}
    return replace(BASE, algo_kwargs=ak, policy_kwargs=pk, **kw)


VARIANTS = {
    "base": variant(),
    "lr1e-4": variant(algo={"learning_rate": 1e-4}),
    "lam0.05": variant(lagrange_lr=0.05),
    "lam0.002": variant(lagrange_lr=0.002),
    "n_steps128": variant(algo={"n_steps": 128, "batch_size": 1024}),
    "net128": variant(policy={"net_arch": [128, 128]}),
    "ent1e-3": variant(algo={"ent_coef": 1e-3}),
    "unconstrained": variant(constraint="none"),
    "std-2": variant(policy={"log_std_init": -2.0}),
    # a first-step block where the spec is admitted charged the episode's steps (fatal)
    "std-2_ff": variant(policy={"log_std_init": -2.0}, fatal_first_block=True),
    "std-2_ff_b0.5": variant(
        policy={"log_std_init": -2.0}, fatal_first_block=True, budget_fraction=0.5
    ),
    "std-2_ff_200k": variant(
        policy={"log_std_init": -2.0}, fatal_first_block=True, total_steps=4 * STEPS
    ),
    # 48 training points instead of 12: the held-out grid's corners better surrounded
    "std-2_ff_200k_ops48": variant(
        policy={"log_std_init": -2.0},
        fatal_first_block=True,
        total_steps=4 * STEPS,
        ops=training_ops(48, seed=0),
    ),
    # the recipe (300 000 steps, a quarter of the spec's cost as budget) and its full-budget twin
    "recipe_full_budget": rl_recipe(0, 6 * STEPS, budget_fraction=1.0),
    "recipe": rl_recipe(0, 6 * STEPS),
    # the recipe trained under the analyzers and a plant drawn per episode (scored so too)
    "recipe_robust": rl_recipe(0, 6 * STEPS, condition="robust"),
    # SAC on the recipe's contract: 8 gradient steps per batch step of 64 columns; the
    # multiplier's step scaled to its ascent after every batch step (PPO's: every 32)
    "recipe_sac": rl_recipe(
        0,
        6 * STEPS,
        algo="sac",
        lagrange_lr=0.01 / 32,
        algo_kwargs={"batch_size": 256, "gradient_steps": 8, "learning_starts": 2048},
    ),
}


def score(s: RLTrainSettings, model: Path | None) -> dict:
    """The measures of :func:`spec_cost` under the paper gate's plain verdict (every variant
    alike: the cost is the fraction of steps blocked, ``mean_blocked``), and the first-step
    blocks where the spec is admitted (``fatal_first_blocks``), from one pass."""
    ev = replace(s, seed=100, fatal_first_block=True)
    policy = None if model is None else RLSupervisor(model).policy_actions
    out = spec_cost(ev, steps=60, policy=policy)
    plain = {k.replace("_blocked", "_cost"): v for k, v in out.items() if "_blocked" in k}
    return {k: v for k, v in out.items() if "_blocked" not in k} | plain


def main() -> None:
    path = Path("results/rl_tune.json")
    done = json.loads(path.read_text()) if path.exists() else {}
    if "spec" not in done:
        done["spec"] = score(BASE, None)
    for name in sys.argv[1:] or [n for n in VARIANTS if n not in done]:
        s = VARIANTS[name]
        t = time.perf_counter()
        log = train(s, ROOT / name)
        r = score(s, ROOT / name / "model.zip")
        r |= {
            "wall_s": log["wall_s"],
            "steps_per_s": log["steps_per_s"],
            "cost_limit": log["cost_limit"],
            "lambda_last": (log["lagrange"] or [{}])[-1].get("lambda"),
            "total_s": time.perf_counter() - t,
        }
        spec = "spec" if s.ops == BASE.ops else f"spec_{name}"  # the spec on the same OPs
        if spec not in done:
            done[spec] = score(s, None)
        done[name] = r
        path.write_text(json.dumps(done, indent=1))
        sp = done[spec]
        print(
            name,
            {k: round(v / sp[k], 3) for k, v in r.items() if k.startswith("mean_")},
            "fatal first blocks",
            r["fatal_first_blocks"],
            "wall",
            round(log["wall_s"]),
            "lambda",
            r["lambda_last"],
            flush=True,
        )


if __name__ == "__main__":
    main()
