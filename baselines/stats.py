"""Aggregate statistics of the benchmark: mean, median and interquartile mean (IQM) with 95 %
stratified-bootstrap confidence intervals, by the method of ``rliable`` (Agarwal et al.,
NeurIPS 2021), the field's standard for reporting RL results.

A score matrix is ``(runs, strata)``. In the benchmark, the runs are the test episodes of a
tier (fixed seeds, disjoint from training) and the strata are the training seeds of a learned
policy (one column for a controller or a single seed). The stratified bootstrap resamples the
episodes within each column, so an interval says how well the tier's episodes pin the figure
down for these policies; how much the figure moves from one training seed to another is
reported beside it (per-seed rows and their spread), not folded into the interval.

The resampling is rliable's stratified percentile bootstrap, written here with numpy and
vectorised over the replications: rliable 1.2 evaluates the statistic in Python once per
replication, 3.2 s for one 50-episode column and 7.9 s for a (50, 3) seed group at 5000
replications (measured beside a training), which made the bootstrap a third of the standard
suite's wall time; the vectorised form takes milliseconds. ``tests/test_stats.py`` holds its
intervals to rliable's on a fixed sample.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["AGGREGATES", "aggregate", "iqm"]

#: The aggregates, in the order :func:`aggregate` computes them.
AGGREGATES = ("mean", "median", "iqm")

#: Bootstrap replications (the interval's ends move by < 1 % of its width between seeds of the
#: bootstrap at this count, on the benchmark's 50-episode tiers).
REPS = 5000


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % of all entries (25 % trimmed each side)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(x, dtype=float)))


def _funcs(x: np.ndarray) -> np.ndarray:
    # rliable's aggregate_median is the median of the per-stratum means; ours is the median of
    # all entries, like the mean and the IQM
    from rliable import metrics

    return np.array([float(np.mean(x)), float(np.median(x)), metrics.aggregate_iqm(x)])


def _replicates(x: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``(reps, 3)``: the mean, median and IQM of ``reps`` stratified resamples of ``x (runs,
    strata)`` (each column's rows drawn with replacement, independently of the other
    columns)."""
    runs, cols = x.shape
    idx = rng.integers(0, runs, size=(reps, runs, cols))
    flat = np.sort(np.take_along_axis(x[None], idx, axis=1).reshape(reps, runs * cols), axis=1)
    n = runs * cols
    k = int(np.floor(0.25 * n))  # scipy's trim_mean (rliable's IQM) cuts floor(n / 4) each end
    iqms = flat[:, k : n - k].mean(axis=1)
    return np.stack([flat.mean(axis=1), np.median(flat, axis=1), iqms], axis=1)


def aggregate(scores: np.ndarray, reps: int = REPS, seed: int = 0) -> dict[str, dict[str, Any]]:
    """Mean, median and IQM of ``scores`` with 95 % stratified-bootstrap percentile intervals.

    Args:
        scores: ``(runs,)`` or ``(runs, strata)`` finite values (e.g. held IAE [m s] of each test
            episode, one column per training seed).
        reps: bootstrap replications, >= 100.
        seed: seed of the bootstrap's resampling (the same seed gives the same interval; numpy's
            global generator is not used).

    Returns:
        ``{"mean" | "median" | "iqm": {"value": float, "ci95": [low, high]}}``.
    """
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"scores must be (runs,) or (runs, strata), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("scores contain NaN or inf")
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 100:
        raise ValueError(f"reps must be an integer >= 100, got {reps!r}")
    point = _funcs(x)
    lo, hi = np.percentile(_replicates(x, reps, np.random.default_rng(seed)), [2.5, 97.5], axis=0)
    return {
        name: {"value": float(point[k]), "ci95": [float(lo[k]), float(hi[k])]}
        for k, name in enumerate(AGGREGATES)
    }
