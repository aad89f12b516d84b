"""Benchmark sweeps: configurations, cells and suites, runners, the store, statistics,
reports, figures and the ``columna-bench`` CLI."""

from .cells import SUITES, Cell, Group, UnknownSuiteError, suite_groups
from .configs import CONFIGS, Config, UnknownConfigError, get_config, register_config
from .names import ConfigName
from .runner import SweepResult, run_cell, run_sweep
from .store import Store, StoreVersionError

__all__ = [
    "CONFIGS",
    "SUITES",
    "Cell",
    "Config",
    "ConfigName",
    "Group",
    "Store",
    "StoreVersionError",
    "SweepResult",
    "UnknownConfigError",
    "UnknownSuiteError",
    "get_config",
    "register_config",
    "run_cell",
    "run_sweep",
    "suite_groups",
    "summarize",
]


def __getattr__(name: str):
    # the statistics load scipy.stats (~1 s): a sweep's workers never need them
    if name == "summarize":
        from .stats import summarize

        return summarize
    raise AttributeError(f"module 'benchmarks' has no attribute {name!r}")
