"""Benchmark sweeps: configurations, cells and suites, runners, the store, statistics,
reports, figures and the ``columna-bench`` CLI."""

from .cells import SUITES, Cell, Group, UnknownSuiteError, suite_groups
from .configs import CONFIGS, Config, UnknownConfigError, get_config, register_config
from .names import ConfigName
from .runner import SweepResult, run_cell, run_sweep
from .stats import summarize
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
