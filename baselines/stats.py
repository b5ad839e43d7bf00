"""Aggregate statistics of the benchmark: mean, median and interquartile mean (IQM) with 95 %
stratified-bootstrap confidence intervals, computed with ``rliable`` (Agarwal et al., NeurIPS
2021), the field's standard for reporting RL results.

A score matrix is ``(runs, strata)``. In the benchmark, the runs are the test episodes of a
tier (fixed seeds, disjoint from training) and the strata are the training seeds of a learned
policy (one column for a controller or a single seed). The stratified bootstrap resamples the
episodes within each column, so an interval says how well the tier's episodes pin the figure
down for these policies; how much the figure moves from one training seed to another is
reported beside it (per-seed rows and their spread), not folded into the interval.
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


def aggregate(scores: np.ndarray, reps: int = REPS, seed: int = 0) -> dict[str, dict[str, Any]]:
    """Mean, median and IQM of ``scores`` with 95 % stratified-bootstrap intervals.

    Args:
        scores: ``(runs,)`` or ``(runs, strata)`` finite values (e.g. held IAE [m s] of each test
            episode, one column per training seed).
        reps: bootstrap replications, >= 100.
        seed: seed of the bootstrap's resampling (the same seed gives the same interval).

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
    from rliable import library as rly

    # rliable 1.2's StratifiedBootstrap draws its indices from numpy's global generator (its
    # random_state is not used), so the call is seeded there and the caller's state restored
    state = np.random.get_state()  # noqa: NPY002 - the legacy global generator is the point
    try:
        np.random.seed(seed)  # noqa: NPY002
        point, ci = rly.get_interval_estimates({"s": x}, _funcs, reps=reps)
    finally:
        np.random.set_state(state)  # noqa: NPY002
    out = {}
    for k, name in enumerate(AGGREGATES):
        lo, hi = float(ci["s"][0, k]), float(ci["s"][1, k])
        out[name] = {"value": float(point["s"][k]), "ci95": [lo, hi]}
    return out
