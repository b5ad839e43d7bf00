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

An episode's metrics (:func:`auv_formation_env.runner.summarize` plus what ``evaluate`` adds)
are flattened to one number per key by :func:`flat_metrics`; :func:`summarize_episodes` gives
each key's mean with the Student-t half-width of its 95 % interval (:func:`mean_ci95`), the
``summary`` of every evaluation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "AGGREGATES",
    "aggregate",
    "iqm",
    "mean_ci95",
    "flat_metrics",
    "summarize_episodes",
    "per_episode",
]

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


def mean_ci95(values: np.ndarray) -> float:
    """Half-width of the 95 % confidence interval of the mean of ``values (n,)`` (Student t; 0
    for fewer than two values), in the unit of the values."""
    n = values.size
    if n < 2:
        return 0.0
    from statistics import NormalDist

    t = {2: 12.71, 3: 4.30, 4: 3.18, 5: 2.78, 6: 2.57, 7: 2.45, 8: 2.36, 9: 2.31, 10: 2.26}.get(
        n, NormalDist().inv_cdf(0.975) * (1 + 2.5 / n)
    )
    return float(t * np.std(values, ddof=1) / math.sqrt(n))


def flat_metrics(m: dict[str, Any]) -> dict[str, float]:
    """One number per metric of an episode's metrics ``m`` (an entry of ``evaluate``'s
    ``episodes``): the IAE per axis and total [m s], the held IAE [m s], the largest summed
    absolute error per axis [m], funnel exits (held) [AUV-steps], return, cost, diverged and
    success (0 or 1), the fractions inside the funnel, and the funnel recoveries."""
    iae = m["iae"]
    return {
        "iae_x": iae["x"],
        "iae_y": iae["y"],
        "iae_z": iae["z"],
        "iae_total": iae["x"] + iae["y"] + iae["z"],
        "iae_held_total": sum(m["iae_held"].values()),
        "max_sum_x": m["max_sum_abs_error"]["x"],
        "max_sum_y": m["max_sum_abs_error"]["y"],
        "max_sum_z": m["max_sum_abs_error"]["z"],
        "funnel_exit_steps": float(m["funnel_exit_steps_total"]),
        "funnel_exit_steps_held": float(m["funnel_exit_steps_held"]),
        "mean_return": m["mean_return"],
        "cost": m["cost"],
        "diverged": float(m["diverged"]),
        "success": float(m["success"]),
        "inside_funnel": m["inside_funnel_fraction"],
        "inside_funnel_steady": m["inside_funnel_fraction_steady"],
        "recoveries": float(m["funnel_recoveries"]),
    }


def summarize_episodes(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean and 95 % CI half-width (:func:`mean_ci95`) of each :func:`flat_metrics` key over
    the episodes ``rows``: ``{key: {"mean", "ci95"}}``."""
    flat = [flat_metrics(r) for r in rows]
    return {
        key: {
            "mean": float(np.mean([f[key] for f in flat])),
            "ci95": mean_ci95(np.array([f[key] for f in flat])),
        }
        for key in flat[0]
    }


def per_episode(res: dict[str, Any], key: str) -> list[float]:
    """The :func:`flat_metrics` value ``key`` of every episode of an evaluation result ``res``
    (``evaluate``'s), in episode order."""
    return [float(flat_metrics(m)[key]) for m in res["episodes"]]
