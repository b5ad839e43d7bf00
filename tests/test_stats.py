"""The benchmark's aggregate statistics (baselines/stats.py) against direct numpy computations."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rliable")

from baselines.stats import aggregate, iqm  # noqa: E402


def _numpy_iqm(x: np.ndarray) -> float:
    v = np.sort(x.ravel())
    n = v.size
    k = int(np.floor(0.25 * n))  # scipy's trim_mean cuts floor(0.25 n) from each end
    return float(v[k : n - k].mean())


def _numpy_stratified_ci(x: np.ndarray, fn, reps: int, rng) -> tuple[float, float]:
    """Percentile interval of fn over bootstrap samples that resample the rows of each column
    independently (a stratified bootstrap with the columns as strata)."""
    runs, cols = x.shape
    vals = np.empty(reps)
    for r in range(reps):
        idx = rng.integers(0, runs, size=(runs, cols))
        vals[r] = fn(np.take_along_axis(x, idx, axis=0))
    return float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))


SAMPLE = np.random.default_rng(7).lognormal(mean=6.0, sigma=0.6, size=(50, 3))


def test_point_estimates_equal_numpy():
    out = aggregate(SAMPLE, reps=200)
    assert out["mean"]["value"] == pytest.approx(SAMPLE.mean(), rel=1e-12)
    assert out["median"]["value"] == pytest.approx(np.median(SAMPLE), rel=1e-12)
    assert out["iqm"]["value"] == pytest.approx(_numpy_iqm(SAMPLE), rel=1e-12)
    assert iqm(SAMPLE) == pytest.approx(_numpy_iqm(SAMPLE), rel=1e-12)
    # the IQM ignores the tails: an outlier moves the mean, not the IQM
    spiked = SAMPLE.copy()
    spiked[0, 0] = 1e9
    assert iqm(spiked) == pytest.approx(iqm(SAMPLE), rel=0.02)
    assert aggregate(spiked, reps=200)["mean"]["value"] > 1e5


@pytest.mark.parametrize("name,fn", [("mean", np.mean), ("iqm", _numpy_iqm)])
def test_intervals_agree_with_a_numpy_bootstrap(name, fn):
    out = aggregate(SAMPLE, reps=4000, seed=1)
    lo, hi = _numpy_stratified_ci(SAMPLE, fn, 4000, np.random.default_rng(2))
    width = hi - lo
    assert out[name]["ci95"][0] <= out[name]["value"] <= out[name]["ci95"][1]
    assert out[name]["ci95"][0] == pytest.approx(lo, abs=0.1 * width)
    assert out[name]["ci95"][1] == pytest.approx(hi, abs=0.1 * width)


@pytest.mark.parametrize("shape", [(50,), (50, 3)])
def test_intervals_agree_with_rliable(shape):
    """The vectorised resampling gives rliable's stratified-bootstrap intervals (the field's
    reference implementation), up to the bootstrap's own noise."""
    from rliable import library as rly
    from rliable import metrics

    from baselines.stats import AGGREGATES

    x = SAMPLE[:, 0] if len(shape) == 1 else SAMPLE
    ours = aggregate(x, reps=3000, seed=5)

    def fns(v):
        return np.array([np.mean(v), np.median(v), metrics.aggregate_iqm(v)])

    np.random.seed(11)  # noqa: NPY002 - rliable 1.2 draws from the global generator
    point, ci = rly.get_interval_estimates({"s": x.reshape(50, -1)}, fns, reps=3000)
    for k, name in enumerate(AGGREGATES):
        assert ours[name]["value"] == pytest.approx(point["s"][k], rel=1e-12)
        width = ci["s"][1, k] - ci["s"][0, k]
        assert width > 0
        assert ours[name]["ci95"][0] == pytest.approx(ci["s"][0, k], abs=0.1 * width)
        assert ours[name]["ci95"][1] == pytest.approx(ci["s"][1, k], abs=0.1 * width)


def test_deterministic_and_one_column():
    a = aggregate(SAMPLE[:, 0], reps=500, seed=3)
    assert a == aggregate(SAMPLE[:, 0], reps=500, seed=3)
    assert a != aggregate(SAMPLE[:, 0], reps=500, seed=4)
    const = aggregate(np.full(20, 5.0), reps=200)
    assert const["iqm"] == {"value": 5.0, "ci95": [5.0, 5.0]}


@pytest.mark.parametrize(
    "bad,match",
    [(np.array([1.0, np.nan]), "NaN"), (np.zeros((2, 2, 2)), "shape"), (np.zeros((0, 1)), "shape")],
)
def test_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        aggregate(bad, reps=200)


def test_global_generator_untouched():  # noqa: NPY002 - the legacy global generator is tested
    np.random.seed(123)  # noqa: NPY002
    expect = np.random.random(3)  # noqa: NPY002
    np.random.seed(123)  # noqa: NPY002
    aggregate(SAMPLE, reps=200, seed=9)
    np.testing.assert_array_equal(np.random.random(3), expect)  # noqa: NPY002
