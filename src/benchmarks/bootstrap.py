"""The suite's bootstrap settings and the two resamplings shared by its statistics: the CI
of a seed mean (Bucket A, the DoE) and the CI of a ratio of counts resampling clusters (the
gate's rates, grid positions). The headline ratio (``paper_stats.bootstrap_ratio``: seeds
jointly over arms and OPs) and the headroom capture (OPs and seeds together) resample their
own statistics, with these settings."""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats as sps

__all__ = [
    "BOOTSTRAP_B",
    "BOOTSTRAP_METHOD",
    "BOOTSTRAP_SEED",
    "CLUSTER_B",
    "MIN_CLUSTERS",
    "cluster_ratio_ci",
    "mean_ci",
    "seed_bootstrap",
]

BOOTSTRAP_SEED = 20260602
#: resamples of a bootstrap over seeds (few values: cheap)
BOOTSTRAP_B = 10_000
#: resamples of a bootstrap over grid positions or cells (many values)
CLUSTER_B = 2000
BOOTSTRAP_METHOD = "percentile bootstrap over seeds (scipy.stats.bootstrap), 95 %"
#: fewer clusters than this get no CI: a percentile bootstrap over a handful of clusters
#: (one OP's five arms, say) undercovers, and its interval would look precise
MIN_CLUSTERS = 10


def mean_ci(v, *, B: int = BOOTSTRAP_B, seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """The 95 % percentile-bootstrap CI of the mean of ``v`` (≥ 2 values); (NaN, NaN) when
    every value is the same (scipy's degenerate case: the caller says what that means)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sps.DegenerateDataWarning)
        res = sps.bootstrap(
            (np.asarray(v, float),),
            np.mean,
            n_resamples=B,
            method="percentile",
            rng=np.random.default_rng(seed),
        )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def cluster_ratio_ci(
    num, den, *, B: int = CLUSTER_B, seed: int = BOOTSTRAP_SEED, min_clusters: int = MIN_CLUSTERS
) -> tuple[float, float] | None:
    """A 95 % percentile bootstrap CI of Σnum / Σden resampling *clusters* (one num, den per
    cluster: a cell, or a grid position with its seeds): the proposals of one episode are not
    independent, so a per-proposal binomial interval would be too narrow. None with fewer
    than ``min_clusters`` clusters (at least 2) that have a denominator: a cluster with none
    adds nothing to resample."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    if np.count_nonzero(den > 0) < max(2, min_clusters):
        return None

    def ratio(n, d, axis=-1):
        with np.errstate(invalid="ignore", divide="ignore"):
            return n.sum(axis=axis) / d.sum(axis=axis)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a resample with no unsafe proposal gives NaN
        res = sps.bootstrap(
            (num, den),
            ratio,
            paired=True,
            vectorized=True,
            n_resamples=B,
            method="percentile",
            rng=np.random.default_rng(seed),
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return None if not (np.isfinite(lo) and np.isfinite(hi)) else (lo, hi)


def seed_bootstrap(n_seeds: int, stat, *, B: int, rng) -> tuple[float, float]:
    """The 95 % percentile bootstrap CI of ``stat`` (seed indices (..., n) → values) over
    ``n_seeds`` seeds, resampled with replacement (identical seeds: a zero-width CI)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sps.DegenerateDataWarning)
        res = sps.bootstrap(
            (np.arange(n_seeds),),
            stat,
            n_resamples=B,
            vectorized=True,
            method="percentile",
            confidence_level=0.95,
            rng=rng,
        )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)
