"""Regenerate ``src/columna_gym/data/operating_points.json`` (about a second)."""

from __future__ import annotations

from pathlib import Path

from columna_gym.operating_points import compute_operating_points, save_operating_points

OUT = Path(__file__).resolve().parents[1] / "src" / "columna_gym" / "data" / "operating_points.json"


def main() -> None:
    ops = compute_operating_points()
    save_operating_points(ops, OUT)
    for op in ops:
        ps = "infeasible" if op.LT_star is None else f"LT*={op.LT_star:.5f} VB*={op.VB_star:.5f}"
        print(
            f"F={op.F:g} zF={op.zF:g}: y_D={op.natural_state[40]:.5f} "
            f"x_B={op.natural_state[0]:.6f} cond={op.cond_natural:.0f} {ps}"
        )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
