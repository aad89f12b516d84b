"""``columna-bench``: the one command-line entry of the suite (a thin layer over the library)."""

from __future__ import annotations

import argparse

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="columna-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("perf", help="speed ratios against same-process baselines")
    args = parser.parse_args(argv)
    if args.command == "perf":
        from .perf import main as perf_main

        return perf_main([])
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
