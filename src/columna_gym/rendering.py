"""The ``rgb_array`` dashboard: compositions and MVs over the episode so far."""

from __future__ import annotations

import numpy as np

__all__ = ["dashboard"]


def dashboard(history: list[dict], *, op, scenario: str, horizon_min: float) -> np.ndarray:
    """An RGB image (H, W, 3) uint8 of y_D, x_B and LT, VB against time (needs matplotlib)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "rgb_array rendering needs matplotlib: pip install 'columna-gym[plot]'"
        ) from exc
    fig = Figure(figsize=(6.4, 4.8), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    t = [0.0] + [h["t_min"] for h in history]

    def series(key):
        return [np.nan] + [h[key] for h in history]

    ax1.plot(t, series("y_D"), "-o", ms=2)
    ax1.axhline(0.99, color="k", lw=0.6, ls="--")
    ax1.set_ylabel("y_D")
    ax2.plot(t, series("x_B"), "-o", ms=2, color="tab:orange")
    ax2.axhline(0.01, color="k", lw=0.6, ls="--")
    ax2.set_ylabel("x_B")
    ax3.plot(t, series("LT"), label="LT")
    ax3.plot(t, series("VB"), label="VB")
    ax3.set_ylabel("kmol/min")
    ax3.set_xlabel("t (min)")
    ax3.set_xlim(0, horizon_min)
    ax3.legend(loc="upper right", fontsize=7)
    fig.suptitle(f"Column A  op=({op[0]:g}, {op[1]:g})  {scenario}", fontsize=9)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
