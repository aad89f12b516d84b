"""Column A at a glance: the nominal gain matrix and three open-loop step responses.

Prints G^LV(0), the disturbance gains, the RGA and the slowest time constants, then simulates
LT +1 %, zF −10 % and F +10 % from the nominal steady state over 0–500 min, prints (y_D, x_B)
at a few times and writes a plot to ``out/step_responses.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from columna_gym import ColumnA


def main(out_dir: Path = Path("out")) -> int:
    col = ColumnA()
    x0 = col.nominal_state()
    p = col.params
    lin = col.linearize(x0, LT=p.L0, VB=p.V0, F=1.0, zF=0.5)
    np.set_printoptions(precision=5, suppress=True)
    print("Column A, LV configuration, nominal steady state (y_D = 0.99, x_B = 0.01)")
    print("G^LV(0), outputs (y_D, x_B) against (LT, VB):\n", lin.G_mv)
    print("Disturbance gains against (F, zF):\n", lin.G_d)
    print(f"RGA lambda_11 = {lin.rga[0, 0]:.3f}; cond(G) = {lin.cond:.1f}")
    print("Slowest time constants (min):", lin.time_constants[:3])

    t = np.arange(0.0, 501.0)
    steps = {
        "LT +1 %": {"LT": 1.01 * p.L0},
        "zF -10 %": {"zF": 0.45},
        "F +10 %": {"F": 1.1},
    }
    results = {name: col.simulate(x0, t, **kw) for name, kw in steps.items()}
    print("\nOpen-loop step responses from the nominal state, (y_D, x_B):")
    print(f"{'step':<10}" + "".join(f"{f't={tk:g}':>22}" for tk in (10, 50, 100, 200, 500)))
    for name, X in results.items():
        cells = "".join(f"{X[k, 40]:>11.6f},{X[k, 0]:>9.6f} " for k in (10, 50, 100, 200, 500))
        print(f"{name:<10}{cells}")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib not installed: no plot)")
        return 0
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for name, X in results.items():
        axes[0].plot(t, X[:, 40], label=name)
        axes[1].plot(t, X[:, 0], label=name)
    axes[0].set(title="distillate y_D", xlabel="t (min)", ylabel="mole fraction")
    axes[1].set(title="bottoms x_B", xlabel="t (min)")
    axes[0].legend()
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "step_responses.png"
    fig.savefig(path, dpi=110)
    print(f"\nplot written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
