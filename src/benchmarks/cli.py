"""``columna-bench``: run | report | perf (a thin layer over the library)."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from pathlib import Path

__all__ = ["EXIT_RETRYABLE", "main"]

#: ``run``'s exit code while cells of its plan failed on infrastructure (rerun them with
#: ``--retry-failed``); 2 is a bad command, or a sweep stopped early (an outage past the
#: maximum, a store it cannot write or read: the same command resumes), 130/143 a signal
EXIT_RETRYABLE = 3


def _split(text: str | None) -> list[str]:
    return [c.strip() for c in (text or "").split(",") if c.strip()]


def _endpoints(a):
    from supervisors.llm.endpoints import resolve_endpoints

    return resolve_endpoints(
        base_url=a.llm_base_url,
        model=a.llm_model,
        family=a.llm_family,
        api_key_env=a.llm_api_key_env,
        endpoints_file=a.llm_endpoints,
        names=_split(a.llm) or None,
        max_concurrency=a.llm_max_concurrency,
        requests_per_min=a.llm_requests_per_min,
    )


def _groups_kw(a, configs) -> dict:
    """What names a sweep's groups (shared by ``run`` and its ``--dry-run``)."""
    conditions = tuple(_split(a.conditions)) or None
    return {
        "configs": configs,
        "seeds": a.seeds,
        "first_seed": a.first_seed,
        "horizon_min": a.horizon_min,
        "conditions": conditions,
    }


def _dry_run(a, configs, specs) -> int:
    from .cells import paired_order
    from .llm import needs_llm
    from .runner import sweep_groups

    groups = sweep_groups(a.suite, endpoints=specs, **_groups_kw(a, configs))
    for g in paired_order(groups):  # in the order the sweep runs them
        for c in g.cells():
            print(c.id)
    print(f"{sum(len(g.scenarios) for g in groups)} cells in {len(groups)} groups (runs)")
    if needs_llm(configs):
        lo, hi = _llm_calls(groups)
        print(f"LLM calls: {lo} (one Optimizer round per cycle) to {hi} (every cycle revised)")
        if a.replay:
            print(f"endpoint: replayed from {a.replay} (no request is made)")
        elif specs is None:
            slots = f"{a.llm_slots} slot(s)" if a.llm_slots else "one slot per worker"
            print(f"endpoint: the embedded SmolLM2-135M server ({slots})")
        for s in specs or ():
            key = f"key from ${s.api_key_env}" if s.api_key_env else "no key"
            rate = f", {s.requests_per_min:g}/min" if s.requests_per_min else ""
            print(
                f"endpoint {s.name}: {s.base_url} model {s.model} ({key}; "
                f"{s.max_concurrency} in flight{rate})"
            )
    return 0


def _llm_calls(groups) -> tuple[int, int]:
    """Optimizer calls an LLM sweep makes: one per cycle, at most the Critic's budget."""
    from columna_gym.env import STEP_MIN
    from columna_gym.scenarios import build_scenario
    from supervisors.llm import Critic

    from .configs import get_config

    lo = 0
    for g in groups:
        cfg = get_config(g.config)
        if not cfg.uses_llm:
            continue
        for arm in g.scenarios:
            sc = build_scenario(arm, op=g.op, protocol=cfg.protocol, horizon_min=g.horizon_min)
            lo += round(sc.horizon_min / STEP_MIN)
    return lo, lo * Critic().max_rounds


def _run(a) -> int:
    from .cells import SUITE_CONFIGS
    from .llm import needs_llm
    from .runner import check_executor, check_supervisors, run_sweep

    if a.configs is not None and not _split(a.configs):  # "," ran the suite's default
        raise ValueError(f"--configs {a.configs!r} names no configuration")
    configs = _split(a.configs) or list(SUITE_CONFIGS.get(a.suite, ("C0", "C1")))
    specs = None if a.replay else _endpoints(a)
    if a.dry_run:
        check_executor(
            a.executor, workers=a.workers, timeout_s=a.group_timeout, llm_groups=a.llm_groups
        )
        check_supervisors(configs)
        if a.replay and needs_llm(configs):  # the groups the replay will run: its endpoints'
            from .llm import recorded_endpoints

            specs = recorded_endpoints(a.replay)
        return _dry_run(a, configs, specs)
    display = _Progress(enabled=not a.no_progress)
    with display, _exit_on_sigterm():
        res = run_sweep(
            a.suite,
            **_groups_kw(a, configs),
            out=a.out,
            executor=a.executor,
            workers=a.workers,
            timeout_s=a.group_timeout,
            address=a.address,
            endpoint=specs,
            record=a.record,
            replay=a.replay,
            embedded_slots=a.llm_slots,
            retry_failed=a.retry_failed,
            progress=display.update,
            on_start=display.started,
            batched=not a.no_batch,
            llm_groups=a.llm_groups,
            outage=_outage(a),
            on_health=display.health,
        )
    print(
        f"{a.suite}: ran {len(res.ran)} groups, skipped {len(res.skipped)} already done, "
        f"{res.failed_cells} failed cells, {res.llm_retries} LLM retries "
        f"({res.llm_wait_s:.1f} s waited), {res.wall_s:.1f} s -> {res.out}"
    )
    if res.retryable_cells:  # SPEC §10: 0 only when every cell is done
        print(
            f"{res.retryable_cells} cells of this plan failed on infrastructure (timeout, "
            "rate limit, 5xx, unreachable, worker died): rerun with --retry-failed"
        )
        return EXIT_RETRYABLE
    return 0


def _outage(a):
    from supervisors.llm.limits import OutagePolicy

    if a.llm_max_outage is None:
        return None
    return OutagePolicy(max_outage_s=a.llm_max_outage)


@contextlib.contextmanager
def _exit_on_sigterm():
    """SIGTERM (``kill``, a scheduler's stop) unwinds like Ctrl-C: the workers and embedded
    servers are stopped and the sweep's run entry is written, marked interrupted."""

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _Progress:
    """rich's progress bar with done / failed / retrying counts, each endpoint's requests
    in flight, requests per minute, an outage, and an ETA from the measured rate."""

    def __init__(self, *, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.failed = self.retries = 0
        self.task = None
        self.bar = None
        self.llm = ""  # the endpoints' line
        self._down: dict[str, float] = {}
        self._t0 = None

    def __enter__(self):
        if self.enabled:
            from rich import progress as rp

            self.bar = rp.Progress(
                rp.TextColumn("[bold]groups"),
                rp.BarColumn(),
                rp.MofNCompleteColumn(),
                rp.TextColumn(
                    "failed cells {task.fields[failed]} · LLM retries {task.fields[retries]}"
                    "{task.fields[llm]}"
                ),
                rp.TimeElapsedColumn(),
                rp.TextColumn("ETA"),
                rp.TimeRemainingColumn(),
                transient=False,
            )
            self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)

    def _task(self, total):
        if self.task is None:
            self.task = self.bar.add_task("sweep", total=total, failed=0, retries=0, llm="")
        return self.task

    def started(self, group) -> None:
        if self.bar is not None:
            self._task(None)

    def health(self, status: dict) -> None:
        """Each endpoint's requests in flight and state, the sweep's requests per minute;
        an outage's start and end as a line of their own."""
        import time

        parts = []
        for name, h in status["endpoints"].items():
            if h["open_since"] is None:
                parts.append(f"{name} {h['in_flight']} in flight")
                if name in self._down:
                    self._say(f"LLM endpoint {name} answers again; resuming")
                    del self._down[name]
                continue
            since = time.strftime("%H:%M:%S", time.localtime(h["open_since"]))
            every = max(1.0, h["probe_s"])
            parts.append(f"{name} unreachable since {since}, probing every {every:g} s")
            if name not in self._down:
                self._down[name] = h["open_since"]
                self._say(
                    f"LLM endpoint {name} unreachable since {since}, probing every {every:g} s "
                    f"(the sweep waits up to {h['max_outage_s']:g} s)"
                )
        self.llm = f" · {' · '.join(parts)} · {status['requests_per_min']:.0f} req/min"
        if self.bar is not None:
            self.bar.update(self._task(None), llm=self.llm)

    def _say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.console.print(text)
        else:
            print(text, file=sys.stderr, flush=True)

    def update(self, gid: str, i: int, n: int, counts: dict) -> None:
        self.failed += counts.get("failed", 0)
        self.retries += counts.get("retries", 0)
        if self.bar is None:
            import time

            self._t0 = self._t0 or time.monotonic()
            eta = (time.monotonic() - self._t0) / max(1, i - 1) * (n - i) if i > 1 else None
            print(
                f"[{i}/{n}] {gid[:60]:<60} failed cells {self.failed} retries {self.retries}"
                f"{self.llm}" + (f" · ETA {eta:.0f} s" if eta is not None else ""),
                file=sys.stderr,
                flush=True,
            )
            return
        self.bar.update(
            self._task(n), total=n, completed=i, failed=self.failed, retries=self.retries
        )


def _report(a) -> int:
    from .report import write_report

    s = write_report(*a.dir, out=a.out)
    where = Path(a.out) if a.out else Path(a.dir[0]) / "report"
    print(f"report: {where}/report.md ({s['cells']} cells, figures: {', '.join(s['figures'])})")
    return 0


def _doe_select(a) -> int:
    from .doe import endpoint_entry, select_sampling, write_selection
    from .store import Store

    store = Store(a.dir)
    sel = select_sampling(store.records())
    print(
        f"{'setting':<44} {'seeds':>5} {'mean IAE':>10} {'CI upper':>10} {'wall P95 s':>10} "
        f"{'tok P95':>8}  passes"
    )
    for st in sel.settings:
        up = "n/a" if st.ci_upper is None else f"{st.ci_upper:.3g}"
        print(
            f"{st.id:<44} {st.seeds:>5} {st.mean_iae:>10.3g} {up:>10} {st.wall_p95_s:>10.3g} "
            f"{st.completion_tokens_p95:>8.0f}  {st.passes}"
        )
    how = "fallback: no setting passed, lowest mean IAE" if sel.fallback else "passes the rule"
    print(f"chosen: {sel.chosen.id} ({how})")
    print(f"selection: {write_selection(a.dir, sel)}")
    endpoints = [e for run in store.runs() for e in run.get("endpoints", [])]
    if endpoints:
        entry = endpoint_entry(a.name, endpoints[-1], sel)
        path = Path(a.write) if a.write else Path(a.dir) / "pinned_endpoint.toml"
        path.write_text(entry)
        print(f"endpoints-file entry [{a.name}]: {path}")
    nxt, seeds = sel.chosen.last_seed + 1, sel.chosen.seeds
    print(
        "confirm on the next seeds: columna-bench run "
        f"doe:{sel.chosen.sampling} --configs {sel.chosen.config} "
        f"--first-seed {nxt} --seeds {seeds} --out {a.dir}-confirm (same endpoint flags)"
    )
    return 0


def _run_parser(r: argparse.ArgumentParser) -> None:
    from .cells import SUITES
    from .configs import CONFIGS
    from .names import USAGE

    r.add_argument(
        "suite",
        help=f"{' | '.join(SUITES)} | custom:F/zF,F/zF[:submetric,...] | doe[:T=.._p=.._R=..]",
    )
    r.add_argument(
        "--configs",
        default=None,
        help=f"comma-separated names {USAGE}; BASE: {', '.join(CONFIGS)} or "
        "import:module:Class (default: the suite's, else C0,C1)",
    )
    r.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="seeds of the stochastic configs (default: 1; the doe suite: 5)",
    )
    r.add_argument("--first-seed", type=int, default=0, help="seeds run from here (default 0)")
    r.add_argument("--executor", default="local", choices=["local", "ray"])
    r.add_argument("--address", default=None, help="Ray cluster address (ray start --head)")
    r.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes / Ray actors (default, or 0: one per core)",
    )
    r.add_argument(
        "--group-timeout",
        "--cell-timeout",
        dest="group_timeout",
        type=float,
        default=1800.0,
        help="seconds per group (its five arms), from when a worker starts it (a batch on the "
        "vector env: the same limit; one that overruns reruns its groups one by one)",
    )
    r.add_argument("--out", default="results/sweep")
    r.add_argument(
        "--horizon-min", type=float, default=None, help="override the protocol horizon (min)"
    )
    r.add_argument(
        "--conditions",
        default=None,
        help="measurement/plant conditions, comma-separated: exact (the paper's column), "
        "analyzer (noisy, delayed analyzers), robust (analyzers and a drawn plant); "
        "default: the suite's (all three for robust16, exact otherwise)",
    )
    r.add_argument(
        "--retry-failed",
        action="store_true",
        help="rerun groups with infrastructure failures (rate limit, 5xx, timeout)",
    )
    r.add_argument("--dry-run", action="store_true", help="list cells, endpoint and LLM calls")
    r.add_argument("--no-progress", action="store_true", help="plain log lines, no progress bar")
    r.add_argument(
        "--no-batch",
        action="store_true",
        help="run the batchable configs one group at a time too (default: in batches on the "
        "vector env, in the worker processes)",
    )
    _llm_arguments(r.add_argument_group("LLM endpoint (default: the embedded SmolLM2-135M server)"))


def _llm_arguments(g) -> None:
    """The LLM endpoint's flags of ``run``."""
    g.add_argument("--llm-base-url", help="OpenAI-compatible base URL, e.g. http://host:8000/v1")
    g.add_argument("--llm-model", help="model id sent in each request")
    g.add_argument("--llm-family", help="request family (default: from the model id); generic")
    g.add_argument(
        "--llm-api-key-env", help="NAME of the environment variable holding the key (never the key)"
    )
    g.add_argument("--llm-endpoints", help="endpoints file (TOML, one table per name)")
    g.add_argument("--llm", help="NAME[,NAME...] of the endpoints file: one run per model")
    g.add_argument(
        "--llm-max-concurrency", type=int, help="requests in flight per endpoint, whole sweep"
    )
    g.add_argument("--llm-requests-per-min", type=float, help="request rate per endpoint")
    g.add_argument(
        "--llm-groups",
        type=int,
        default=None,
        help="LLM groups run at once per endpoint, on threads of the workers (default: the "
        "endpoint's --llm-max-concurrency, so that many requests stay in flight)",
    )
    g.add_argument(
        "--llm-max-outage",
        type=float,
        default=None,
        help="seconds a sweep waits for an endpoint that went down (default 900); then it "
        "stops, everything done stored, and the same command resumes",
    )
    g.add_argument(
        "--llm-slots",
        type=int,
        default=None,
        help="embedded server processes, one request each (default: one per worker)",
    )
    g.add_argument("--record", help="write every LLM group's transcript to this directory")
    g.add_argument("--replay", help="rerun from recorded transcripts: zero requests")


def _parser() -> argparse.ArgumentParser:
    from . import perf

    ap = argparse.ArgumentParser(prog="columna-bench", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    _run_parser(sub.add_parser("run", help="run a suite of cells (resumable)"))
    rep = sub.add_parser("report", help="statistics, tables and figures of a sweep directory")
    rep.add_argument(
        "dir",
        nargs="+",
        help="a sweep directory; several: one report over sweeps of one suite (needs --out)",
    )
    rep.add_argument("--out", default=None, help="the report's folder (default DIR/report)")
    ds = sub.add_parser("doe-select", help="the sampling selection rule over a doe sweep")
    ds.add_argument("dir")
    ds.add_argument("--name", default="pinned", help="name of the endpoints-file entry")
    ds.add_argument("--write", help="where to write the entry (default DIR/pinned_endpoint.toml)")
    mx = sub.add_parser("export-minari", help="a sweep's episodes as a Minari dataset")
    mx.add_argument("dir")
    mx.add_argument("--dataset-id", required=True, help="namespace/name-vN, e.g. columna/h16-v0")
    mx.add_argument("--configs", default=None, help="comma-separated (default: all)")
    pf = sub.add_parser("perf", help="speed ratios against same-process baselines")
    perf.add_arguments(pf, slots_help="server processes when shared")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    from columna_gym.errors import ColumnaError
    from columna_gym.extras import MissingExtraError
    from gate.errors import GateError
    from supervisors.llm.errors import LLMError

    known = (ColumnaError, LLMError, GateError, MissingExtraError)
    try:
        if a.command == "run":
            return _run(a)
        if a.command == "report":
            return _report(a)
        if a.command == "doe-select":
            return _doe_select(a)
        if a.command == "export-minari":
            from .offline import export_minari

            res = export_minari(a.dir, a.dataset_id, configs=_split(a.configs) or None)
            print(
                f"{res['dataset_id']}: {res['episodes']} episodes "
                f"({res['skipped']} cells without one skipped)"
            )
            return 0
        from .perf import run as perf_run

        return perf_run(a)
    except (*known, ValueError, RuntimeError, KeyError, OSError) as exc:
        # OSError: a path that cannot be made or written (a file where a directory goes)
        msg = " ".join(str(exc).split())
        print(f"columna-bench: error: {type(exc).__name__}: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a sweep has logged its run; its finished groups are stored
        print("columna-bench: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
