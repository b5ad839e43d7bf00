"""Tests of auv_formation_env.signals (harmonic time signals) and auv_formation_env.rng."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env import rng
from auv_formation_env.signals import (
    Harmonic,
    eval_packed,
    pack_signals,
    sig_value,
    sig_value_rate,
)

HSET = settings(max_examples=60, deadline=None, database=None)

term = st.tuples(
    st.floats(-5.0, 5.0, allow_nan=False),
    st.floats(0.0, 2.0, allow_nan=False),
    st.floats(-4.0, 4.0, allow_nan=False),
)
harmonics = st.builds(
    Harmonic,
    bias=st.floats(-10.0, 10.0, allow_nan=False),
    slope=st.floats(-1.0, 1.0, allow_nan=False),
    terms=st.lists(term, max_size=4).map(tuple),
)
times = st.floats(0.0, 1000.0, allow_nan=False)


# --------------------------------------------------------------------------- signals


def test_harmonic_value_by_hand():
    h = Harmonic(bias=1.0, slope=0.5, terms=((2.0, 0.1, 0.3), (-1.0, 2.0, 0.0)))
    t = 3.7
    expected = 1.0 + 0.5 * t + 2.0 * math.cos(0.1 * t + 0.3) - math.cos(2.0 * t)
    assert h(t) == pytest.approx(expected, rel=1e-14)
    assert isinstance(h(t), float)
    ts = np.array([0.0, 1.0, 2.0])
    np.testing.assert_allclose(h(ts), [h(0.0), h(1.0), h(2.0)])
    assert Harmonic.constant(4.2)(123.0) == 4.2
    assert Harmonic.constant(4.2).rate(123.0) == 0.0


@HSET
@given(harmonics, times)
def test_rate_equals_finite_difference(h, t):
    step = 1e-5
    fd = (h(t + step) - h(t - step)) / (2 * step)
    scale = 1.0 + abs(h.slope) + sum(abs(a) * w * (1 + w) for a, w, _ in h.terms)
    assert h.rate(t) == pytest.approx(fd, abs=1e-6 * scale)


@HSET
@given(
    st.floats(-5.0, 5.0, allow_nan=False),
    st.floats(0.0, 2.0, allow_nan=False),
    st.floats(-4.0, 4.0, allow_nan=False),
    times,
)
def test_from_parts_sin_terms_equal_sin(a, w, p, t):
    h = Harmonic.from_parts(bias=0.5, sin=[(a, w, p)])
    assert h(t) == pytest.approx(0.5 + a * math.sin(w * t + p), abs=1e-9)
    assert h.rate(t) == pytest.approx(a * w * math.cos(w * t + p), abs=1e-9)
    c = Harmonic.from_parts(cos=[(a, w, p)])
    assert c(t) == pytest.approx(a * math.cos(w * t + p), abs=1e-12)


@HSET
@given(harmonics, times)
def test_compiled_sig_value_equals_call(h, t):
    row = pack_signals([h])[0]
    assert sig_value(row, t) == pytest.approx(h(t), rel=1e-12, abs=1e-12)
    v, dv = sig_value_rate(row, t)
    assert v == pytest.approx(h(t), rel=1e-12, abs=1e-12)
    assert dv == pytest.approx(h.rate(t), rel=1e-12, abs=1e-12)


@HSET
@given(st.lists(harmonics, min_size=1, max_size=5), times)
def test_eval_packed_equals_call_with_padding(hs, t):
    packed = pack_signals(hs, n_terms=max(h.n_terms for h in hs) + 2)
    values, rates = eval_packed(packed, t)
    np.testing.assert_allclose(values, [h(t) for h in hs], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rates, [h.rate(t) for h in hs], rtol=1e-12, atol=1e-12)
    for k, h in enumerate(hs):
        assert sig_value(packed[k], t) == pytest.approx(h(t), rel=1e-12, abs=1e-12)


def test_pack_signals_layout():
    hs = [Harmonic(1.0, 2.0, ((3.0, 4.0, 5.0),)), Harmonic(-1.0)]
    packed = pack_signals(hs)
    np.testing.assert_array_equal(packed, [[1.0, 2.0, 3.0, 4.0, 5.0], [-1.0, 0.0, 0.0, 0.0, 0.0]])
    assert pack_signals(hs, n_terms=3).shape == (2, 11)
    assert pack_signals([Harmonic(1.0)]).shape == (1, 2)
    # Batched packed arrays evaluate element-wise.
    v, r = eval_packed(np.stack([packed, packed]), 2.0)
    assert v.shape == (2, 2) and r.shape == (2, 2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"bias": math.nan},
        {"slope": math.inf},
        {"terms": ((1.0, math.nan, 0.0),)},
        {"terms": ((1.0, 2.0),)},
    ],
)
def test_invalid_harmonic_raises(kwargs):
    with pytest.raises(ValueError, match="harmonic"):
        Harmonic(**kwargs)


# --------------------------------------------------------------------------- rng


KEY = rng.formation_keys(12345)[0]
N = 100_000


def test_formation_keys_deterministic_and_distinct():
    a = rng.formation_keys([0, 1, 2, 3])
    b = rng.formation_keys([0, 1, 2, 3])
    assert a.dtype == np.uint64 and a.shape == (4,)
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 4
    assert rng.formation_keys(7).shape == (1,)
    assert rng.formation_keys(7)[0] == rng.formation_keys([5, 7])[1]
    assert rng.formation_keys(7)[0] != rng.formation_keys(8)[0]


def test_formation_keys_reject_negative_seeds():
    with pytest.raises(ValueError, match="seeds"):
        rng.formation_keys([1, -2])


def test_uniform_in_unit_interval_and_deterministic():
    u = rng.uniform_np(KEY, 0, N)
    assert np.all(u >= 0.0) and np.all(u < 1.0)
    np.testing.assert_array_equal(u, rng.uniform_np(KEY, 0, N))
    for c in (0, 1, 17, 99_999):
        assert rng.uniform(KEY, np.int64(c)) == u[c]
        assert rng.uniform(KEY, np.int64(c)) == rng.uniform(KEY, np.int64(c))
    # A window of the stream is the stream: the value depends on (key, counter) only.
    np.testing.assert_array_equal(rng.uniform_np(KEY, 500, 100), u[500:600])
    # Distinct values: no short cycle.
    assert np.unique(u).size == N


def test_different_keys_give_different_streams():
    k2 = rng.formation_keys(12346)[0]
    u1, u2 = rng.uniform_np(KEY, 0, N), rng.uniform_np(k2, 0, N)
    assert np.mean(u1 == u2) < 1e-3
    assert abs(np.corrcoef(u1, u2)[0, 1]) < 5 / math.sqrt(N)


def test_uniform_moments_within_statistical_bounds():
    u = rng.uniform_np(KEY, 0, N)
    # mean 1/2 (sd sqrt(1/12 / N)), variance 1/12 (sd sqrt(1/180 / N)), 5 sigma bounds.
    assert abs(u.mean() - 0.5) < 5 * math.sqrt(1 / 12 / N)
    assert abs(u.var() - 1 / 12) < 5 * math.sqrt(1 / 180 / N)
    # Lag-1 autocorrelation ~ 0 (consecutive counters are independent).
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 5 / math.sqrt(N)
    # Ten equal bins, each within 5 sigma of N / 10.
    counts = np.histogram(u, bins=10, range=(0.0, 1.0))[0]
    assert np.all(np.abs(counts - N / 10) < 5 * math.sqrt(N * 0.1 * 0.9))


def test_normal_pair_moments_within_statistical_bounds():
    n_pairs = N // 2
    z = np.array([rng.normal_pair(KEY, np.int64(2 * k)) for k in range(n_pairs)])
    assert np.all(np.isfinite(z))
    z0, z1 = z[:, 0], z[:, 1]
    flat = z.ravel()
    m = flat.size
    assert abs(flat.mean()) < 5 / math.sqrt(m)
    assert abs(flat.var() - 1.0) < 5 * math.sqrt(2 / m)
    assert abs(np.corrcoef(z0, z1)[0, 1]) < 5 / math.sqrt(n_pairs)
    # Tails of a standard normal: P(|Z| > 1.96) = 0.05.
    frac = np.mean(np.abs(flat) > 1.959963984540054)
    assert abs(frac - 0.05) < 5 * math.sqrt(0.05 * 0.95 / m)
    # Deterministic.
    assert rng.normal_pair(KEY, np.int64(10)) == rng.normal_pair(KEY, np.int64(10))
