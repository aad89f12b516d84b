"""The learning curves of the shipped ``RL`` seeds (docs/rl_gate_learning_curves.png), from
their training logs: the training episodes' return (IAE + λ·blocked proposals, a rolling
mean over 200 episodes of the batch), and per rollout the mean cost (the gate's verdict on
the stochastic policy's proposals) against the budget (the spec's own cost), and λ.

    python scripts/rl_campaign/curves.py [results/rl] [docs/rl_gate_learning_curves.png]
"""

import argparse
import csv
import json
from pathlib import Path

import matplotlib
import matplotlib.ticker
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("root", nargs="?", type=Path, default=Path("results/rl"))
ap.add_argument("dest", nargs="?", type=Path, default=Path("docs/rl_gate_learning_curves.png"))
args = ap.parse_args()
root, dest = args.root, args.dest
seeds = sorted(root.glob("seed*"))
if not seeds:  # a typo wrote three empty axes over the docs' figure
    ap.error(f"no seed* training folders in {root}")
fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(13, 3.8))
for d in seeds:
    with (d / "env0.monitor.csv").open() as fh:
        next(fh)
        rows = [(float(r["l"]), -float(r["r"])) for r in csv.DictReader(fh)]
    length, ret = np.array(rows).T
    k = min(200, len(ret))  # a short run: one window over all of it
    roll = np.convolve(ret, np.ones(k) / k, mode="valid")
    a0.plot(np.cumsum(length)[k - 1 :], roll, label=d.name)
    log = json.loads((d / "train_log.json").read_text())
    h = log["lagrange"]
    t = [x["timesteps"] for x in h]
    a1.plot(
        t, [x["mean_cost"] for x in h], lw=0.8, label=f"{d.name} (budget {log['cost_limit']:.3f})"
    )
    a2.plot(t, [x["lambda"] for x in h], label=d.name)
a0.set(
    xlabel="environment steps (thousands)",
    ylabel="episode IAE + λ·cost (rolling 200)",
    yscale="log",
)
a1.set(xlabel="environment steps (thousands)", ylabel="mean gate-verdict cost per step (rollout)")
a2.set(xlabel="environment steps (thousands)", ylabel="Lagrange multiplier λ")
for a in (a0, a1, a2):
    a.legend(fontsize=7)
    a.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v / 1000:g}"))
fig.suptitle(f"RL (PPO-Lagrangian on the paper gate's verdict): training, {len(seeds)} seeds")
fig.tight_layout()
fig.savefig(dest, dpi=100)
print("wrote", dest)
