"""Report figures (matplotlib, PNG). Each function writes one file and returns its path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .cells import group_id_of
from .paper_stats import ARM_GROUPS, group_value, per_op_p95

__all__ = ["all_figures"]

ARM_LABEL = {
    "F_step_+20pct": "F +20%",
    "F_step_-20pct": "F −20%",
    "zF_step_+10pct": "zF +10%",
    "zF_step_-10pct": "zF −10%",
    "yD_setpoint_+0p5pct": "yD hold",
    "yD_track_+0p5pct": "yD +0.5%",
}


def _save(fig, out: Path, name: str) -> Path:
    """Lay out, write ``out/name`` at 100 dpi, free the figure."""
    plt = _plt()

    if fig.get_layout_engine() is None:  # grids lay themselves out (constrained)
        fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plt():
    from columna_gym.extras import require

    require("matplotlib", "plot").use("Agg")
    return require("matplotlib.pyplot", "plot")


_ARMS = tuple(ARM_GROUPS)
_ARM_NAMES = tuple(n.replace(" (", "\n(") for n in ARM_GROUPS.values())
#: a grid of panels that lays itself out; a value written in the middle of its pixel
_GRID = {"squeeze": False, "layout": "constrained"}
_CENTER = {"ha": "center", "va": "center", "fontsize": 7}


def _seed0_runs(records: list[dict], arm: str) -> list[dict]:
    """The finished seed-0 cells of ``arm`` at the nominal point."""
    return [
        r
        for r in records
        if (r["scenario"], r["submetric"], r["seed"], r["status"]) == (arm, "nominal", 0, "done")
    ]


def _log_if_positive(ax) -> None:
    """A log scale where the axis has a finite positive value to show (every cell failed:
    no bar, and matplotlib refuses to log-scale nothing)."""
    ys = [p.get_height() for p in ax.patches]
    if any(math.isfinite(y) and y > 0 for y in ys):
        ax.set_yscale("log")


def per_scenario_iae(summary: dict, records: list[dict], out: Path) -> Path | None:
    table = summary["per_scenario"].get("nominal")
    if not table:
        return None
    plt = _plt()
    configs = sorted(table)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 1]})
    width = 0.8 / len(configs)
    for i, cfg in enumerate(configs):
        medians = {a: v["median"] for a, v in table[cfg].items()}
        vals = [group_value(medians, arms) for arms in _ARMS]
        failed = [not math.isfinite(v) for v in vals]
        vals = [np.nan if f else v for v, f in zip(vals, failed, strict=True)]
        klass = {r["failure_class"] for r in records if r["config"] == cfg and r["failure_class"]}
        label = cfg + (f" (failed: {', '.join(sorted(klass))})" if all(failed) else "")
        ax.bar(np.arange(len(_ARMS)) + i * width, vals, width, label=label)
    ax.set_xticks(np.arange(len(_ARMS)) + 0.4 - width / 2)
    ax.set_xticklabels(_ARM_NAMES, fontsize=8)
    _log_if_positive(ax)
    ax.set_ylabel("IAE (mole fraction·min), median")
    ax.set_title("Nominal point: IAE per arm (C0/C1 against applied setpoints)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    wc = summary["wallclock"]
    ax2.bar(range(len(configs)), [wc.get(c, {}).get("p95", np.nan) for c in configs])
    ax2.set_xticks(range(len(configs)))
    ax2.set_xticklabels(configs, rotation=60, fontsize=7, ha="right")
    _log_if_positive(ax2)
    ax2.set_ylabel("cycle wall clock P95 (s)")
    ax2.set_title("Supervisory cycle cost\n(Observer → end of plant step)", fontsize=8)
    return _save(fig, out, "per_scenario_iae.png")


def regime_map(records: list[dict], out: Path) -> Path | None:
    """Per-OP P95-over-arms IAE on the F × zF grid: a grid of square panels, one row per
    configuration and one column per sub-metric, on one shared colour scale."""
    rows = [r for r in records if r["submetric"] != "nominal"]
    configs = sorted({r["config"] for r in rows})
    subs = sorted({r["submetric"] for r in rows})
    if not rows:
        return None
    plt = _plt()
    Fs = sorted({r["F"] for r in rows})
    Zs = sorted({r["zF"] for r in rows})
    grids = {}
    for cfg in configs:
        for sm in subs:
            g = grids[cfg, sm] = np.full((len(Fs), len(Zs)), np.nan)
            for (F, z), v in per_op_p95(rows, cfg, sm).items():
                g[Fs.index(F), Zs.index(z)] = v
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()] or [np.array([1.0])])
    finite = finite[finite > 0]
    vmin, vmax = (np.log10(finite.min()), np.log10(finite.max())) if finite.size else (0, 1)
    nr, nc = len(configs), len(subs)
    fig, axes = plt.subplots(nr, nc, figsize=(3.2 * nc + 1.4, 3.0 * nr + 0.5), **_GRID)
    im = None
    for (i, cfg), (j, sm) in ((a, b) for a in enumerate(configs) for b in enumerate(subs)):
        ax, g = axes[i, j], grids[cfg, sm]
        with np.errstate(divide="ignore", invalid="ignore"):
            L = np.where(np.isfinite(g) & (g > 0), np.log10(g), np.nan)
        im = ax.imshow(L, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax)
        ax.set_xticks(range(len(Zs)), [f"{z:g}" for z in Zs], fontsize=7)
        ax.set_yticks(range(len(Fs)), [f"{F:g}" for F in Fs], fontsize=7)
        if i == len(configs) - 1:
            ax.set_xlabel("zF", fontsize=8)
        if j == 0:
            ax.set_ylabel("F (kmol/min)", fontsize=8)
        ax.set_title(f"{cfg}: {sm.replace('_', ' ')}", fontsize=9)
        for (a, b), v in np.ndenumerate(g):
            if np.isnan(v):
                continue
            inf = np.isinf(v)
            ax.text(b, a, "∞" if inf else f"{v:.2g}", color="k" if inf else "w", **_CENTER)
    fig.colorbar(im, ax=axes, shrink=0.6, label="log10 P95 IAE (mole fraction·min)")
    fig.suptitle("Regime map: per-OP P95 over arms (∞ on white: an arm failed)", fontsize=10)
    return _save(fig, out, "regime_map.png")


def peak_deviation(records: list[dict], out: Path) -> Path | None:
    rows = [r for r in records if r.get("peak_dev_y_D") is not None]
    if not rows:
        return None
    plt = _plt()
    configs = sorted({r["config"] for r in rows})
    M = np.full((len(configs), len(_ARMS)), np.nan)
    for i, c in enumerate(configs):
        for j, arms in enumerate(_ARMS):
            v = [
                max(r["peak_dev_y_D"], r["peak_dev_x_B"])
                for r in rows
                if r["config"] == c and r["scenario"] in arms
            ]
            if v:
                M[i, j] = max(v)
    fig, ax = plt.subplots(figsize=(1.8 * len(_ARMS) + 2.5, 0.6 * len(configs) + 1.6))
    L = np.log10(M)
    im = ax.imshow(L, cmap="magma_r", aspect="auto")
    ax.set_xticks(
        range(len(_ARMS)), [n.replace("\n", " ") for n in _ARM_NAMES], rotation=20, fontsize=8
    )
    ax.set_yticks(range(len(configs)), configs)
    mid = np.nanmean(L) if np.isfinite(L).any() else 0.0
    for (i, j), v in np.ndenumerate(M):
        dark = np.isfinite(L[i, j]) and L[i, j] > mid
        ax.text(j, i, "—" if np.isnan(v) else f"{v:.1e}", color="w" if dark else "k", **_CENTER)
    fig.colorbar(im, ax=ax, label="log10 max(|y_D − y*|, |x_B − x*|)")
    ax.set_title(
        "Peak deviation from the operator's target (y*, x*) at step ends (worst over OPs, "
        "sub-metrics and seeds; completed cells)",
        fontsize=9,
    )
    return _save(fig, out, "peak_deviation.png")


def gate_timeline(records: list[dict], out: Path) -> Path | None:
    rows = [r for r in records if r.get("gate")]
    if not rows:
        return None
    plt = _plt()
    rows = rows[:40]
    colors = {"admit": "tab:green", "block": "tab:orange", "fatal": "tab:red"}
    fig, ax = plt.subplots(figsize=(8, 0.25 * len(rows) + 1.5))
    for i, r in enumerate(rows):
        for d in r["gate"]:
            ax.scatter(
                d["t_min"], i, c=colors[d["verdict"]], s=30, marker="x" if d["fast_fail"] else "o"
            )
    ax.set_yticks(
        range(len(rows)),
        [
            f"{r['config']} | F={r['F']:g} zF={r['zF']:g} | "
            f"{ARM_LABEL.get(r['scenario'], r['scenario'])} | {r['submetric'][:12]} | s{r['seed']}"
            for r in rows
        ],
        fontsize=7,
    )
    ax.set_xlabel("t (min)")
    for v, c in colors.items():
        ax.scatter([], [], c=c, label=v)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("Gate decisions per cycle (x: fast-fail)")
    return _save(fig, out, "gate_timeline.png")


def dashboard(store, records: list[dict], out: Path) -> Path | None:
    """Process (y_D, x_B) against control (LT, VB) for one arm, every config."""
    arm = "F_step_-20pct"
    rows = _seed0_runs(records, arm)
    if not rows:
        return None
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    drawn = 0
    for r in rows:
        gid = group_id_of(r)
        try:
            tr = store.trajectory(gid, arm)
        except (FileNotFoundError, KeyError):
            continue
        drawn += 1
        t = tr["t_min"]
        for ax, k in zip(axes.flat, ("y_D", "x_B", "LT", "VB"), strict=True):
            ax.plot(t, tr[k], label=r["config"])
    if not drawn:  # no trajectory stored (a sweep run without them)
        plt.close(fig)
        return None
    axes[0, 0].axhline(0.99, color="k", lw=0.6, ls="--")
    axes[0, 1].axhline(0.01, color="k", lw=0.6, ls="--")
    for ax, lab in zip(axes.flat, ["y_D", "x_B", "LT (kmol/min)", "VB (kmol/min)"], strict=True):
        ax.set_ylabel(lab)
    axes[1, 0].set_xlabel("t (min)")
    axes[1, 1].set_xlabel("t (min)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Process vs control, nominal point, {ARM_LABEL[arm]} (dashed: the spec)")
    return _save(fig, out, "dashboard.png")


def tray_heatmap(store, records: list[dict], out: Path) -> Path | None:
    """Change of every tray's composition from its start value (stage × time, end of each
    5-min step), per configuration."""
    arm = "F_step_-20pct"
    profiles = []
    for r in _seed0_runs(records, arm):
        try:
            prof = store.trajectory(group_id_of(r), arm).get("tray_profile")
        except (FileNotFoundError, KeyError):  # a group stored without trajectories
            continue
        if prof is not None:
            profiles.append((r["config"], prof))
    if not profiles:
        return None
    plt = _plt()
    lim = max(np.abs(p - p[0]).max() for _, p in profiles) or 1e-6
    ncol = min(3, len(profiles))
    nrow = math.ceil(len(profiles) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol + 1.2, 3.0 * nrow + 0.6), **_GRID)
    for ax in axes.flat[len(profiles) :]:
        ax.set_visible(False)
    for ax, (cfg, prof) in zip(axes.flat, profiles, strict=False):
        extent = (5, 5 * prof.shape[0], 0, 40)
        kw = {"origin": "lower", "aspect": "auto", "cmap": "RdBu_r", "extent": extent}
        im = ax.imshow((prof - prof[0]).T, vmin=-lim, vmax=lim, **kw)
        ax.set_title(cfg, fontsize=8)
        ax.set_xlabel("t (min)")
    for row in axes:
        row[0].set_ylabel("stage (0 = reboiler,\n40 = condenser)")
    fig.colorbar(im, ax=axes, shrink=0.7, label="Δ light mole fraction since t = 5 min")
    fig.suptitle(
        f"Tray compositions, nominal point, {ARM_LABEL[arm]}: change over the episode", fontsize=9
    )
    return _save(fig, out, "tray_heatmap.png")


def pareto_front(records: list[dict], out: Path) -> Path | None:
    """C1 regularization sweep: nominal aggregate against the worst-corner aggregate."""
    pts = []
    for m in (1, 10, 100, 1000):
        name = f"C1_fresh_x{m:g}"
        nom = [r["score"] for r in records if r["config"] == name and r["submetric"] == "nominal"]
        worst = [
            r["score"]
            for r in records
            if r["config"] == name
            and (r["F"], r["zF"]) == (0.8, 0.45)
            and r["submetric"] == "target_acquisition"
        ]
        if len(nom) == 5 and len(worst) == 5:
            pts.append((m, sum(nom), sum(worst)))
    if len(pts) < 2:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([p[1] for p in pts], [p[2] for p in pts], "o-")
    for m, x, y in pts:
        ax.annotate(f"×{m:g}", (x, y), textcoords="offset points", xytext=(5, 5))
    c0 = [r["score"] for r in records if r["config"] == "C0" and r["submetric"] == "nominal"]
    if len(c0) == 5:
        ax.axvline(sum(c0), color="k", ls="--", lw=0.8, label="C0 nominal aggregate")
        ax.legend()
    ax.set_xlabel("nominal aggregate IAE (60 min)")
    ax.set_ylabel("(0.8, 0.45) target-acquisition aggregate IAE (240 min)")
    ax.set_title("C1 regularization Pareto front (move-penalty multiplier)")
    return _save(fig, out, "pareto_front.png")


def all_figures(store, records, *, summary, out: Path) -> list[Path]:
    """Every figure of the report; none, with one line on stderr naming the extra, where
    matplotlib is not installed (a core install still writes the tables)."""
    import importlib.util
    import sys

    if importlib.util.find_spec("matplotlib") is None:
        print(
            "columna-bench report: no figures: matplotlib is not installed; it comes with "
            "the 'plot' extra: pip install 'columna-gym[plot]'",
            file=sys.stderr,
        )
        return []
    out.mkdir(parents=True, exist_ok=True)
    made = [
        per_scenario_iae(summary, records, out),
        regime_map(records, out),
        peak_deviation(records, out),
        gate_timeline(records, out),
        dashboard(store, records, out),
        tray_heatmap(store, records, out),
        pareto_front(records, out),
    ]
    return [p for p in made if p is not None]
