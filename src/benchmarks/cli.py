"""``columna-bench``: run | report | perf (a thin layer over the library)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def _run(a) -> int:
    from .cells import suite_groups
    from .runner import run_sweep

    configs = [c.strip() for c in a.configs.split(",") if c.strip()]
    groups = suite_groups(a.suite, configs, a.seeds)  # validates suite and configs
    if a.dry_run:
        for g in groups:
            for c in g.cells():
                print(c.id)
        print(f"{sum(len(g.scenarios) for g in groups)} cells in {len(groups)} groups")
        return 0

    def progress(gid, i, n):
        print(f"\r[{i}/{n}] {gid[:70]:<70}", end="", file=sys.stderr, flush=True)

    res = run_sweep(
        a.suite,
        configs=configs,
        seeds=a.seeds,
        out=a.out,
        executor=a.executor,
        workers=a.workers,
        timeout_s=a.cell_timeout,
        address=a.address,
        retry_failed=a.retry_failed,
        progress=progress,
    )
    print(file=sys.stderr)
    print(
        f"{a.suite}: ran {len(res.ran)} groups, skipped {len(res.skipped)} already done, "
        f"{res.failed_cells} failed cells, {res.wall_s:.1f} s -> {res.out}"
    )
    return 0


def _report(a) -> int:
    from .report import write_report

    s = write_report(a.dir)
    print(
        f"report: {a.dir}/report/report.md ({s['cells']} cells, figures: {', '.join(s['figures'])})"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="columna-bench", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a suite of cells (resumable)")
    r.add_argument("suite", help="nominal | headline16 | screening | gate_pass")
    r.add_argument("--configs", default="C0,C1")
    r.add_argument("--seeds", type=int, default=1)
    r.add_argument("--executor", default="local", choices=["local", "ray"])
    r.add_argument("--address", default=None, help="Ray cluster address")
    r.add_argument("--workers", type=int, default=None)
    r.add_argument("--cell-timeout", type=float, default=1800.0, help="per group, seconds")
    r.add_argument("--out", default="results/sweep")
    r.add_argument(
        "--retry-failed",
        action="store_true",
        help="rerun groups with infrastructure failures (rate limit, 5xx, timeout)",
    )
    r.add_argument("--dry-run", action="store_true", help="list the cells and exit")
    rep = sub.add_parser("report", help="statistics, tables and figures of a sweep directory")
    rep.add_argument("dir")
    sub.add_parser("perf", help="speed ratios against same-process baselines")
    a = ap.parse_args(argv)
    try:
        if a.command == "run":
            return _run(a)
        if a.command == "report":
            return _report(a)
        from .perf import main as perf_main

        return perf_main([])
    except (ValueError, RuntimeError, KeyError) as exc:
        print(f"columna-bench: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
