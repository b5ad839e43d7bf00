"""The disturbance's kernel phases against their definitions (numpy)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest

from auv_formation_env import disturbances as ds
from auv_formation_env.disturbances import Disturbance
from auv_formation_env.rng import formation_keys, normal_pair


@nb.njit
def _current_at(dsig, dscale, t):
    out = np.empty(5)
    ds.current(dsig, dscale, 0, t, out)
    return out


def test_kernel_current_is_the_deterministic_part():
    d = Disturbance(channels=Disturbance.paper().channels, scale=2.5)
    dsig, dscale = d.packed()[None], np.array([d.scale])
    for t in (0.0, 0.37, 12.5, 299.99):
        np.testing.assert_allclose(
            _current_at(dsig, dscale, t), d.deterministic(t), rtol=1e-14, atol=1e-14
        )


@nb.njit
def _gm_run(gm, key, n_auv, dt, n_steps, g):
    on, phi, kick = ds.gm_coefficients(gm, 0, dt)
    for k in range(n_steps):
        for i in range(n_auv):
            if on:
                ds.gm_step(g, gm, key, 0, i, k, n_auv, phi, kick)
    return on, phi, kick


@pytest.mark.long
def test_gm_step_is_the_exact_ou_discretisation_of_the_documented_draws():
    d = Disturbance(gm_sigma=(1.0, 2.0, 0.0, 0.5, 3.0), gm_tau=4.0)
    gm = d.gm_packed()[None]
    assert gm[0, ds.GM_TAU] == 4.0
    key = formation_keys(np.array([17]))[0]
    n_auv, dt, n = 3, 0.05, 40
    g0 = np.random.default_rng(0).normal(size=(1, n_auv, 5))
    g = g0.copy()
    on, phi, kick = _gm_run(gm, key, n_auv, dt, n, g)
    assert on and phi == pytest.approx(math.exp(-dt / 4.0), rel=1e-15)
    want = g0[0].copy()
    sigma = np.array(d.gm_sigma)
    for k in range(n):
        for i in range(n_auv):
            base = (k * n_auv + i) * ds.GM_DRAWS
            z = [
                *normal_pair(key, base),
                *normal_pair(key, base + 2),
                normal_pair(key, base + 4)[0],
            ]
            want[i] = phi * want[i] + sigma * math.sqrt(1 - phi**2) * np.array(z)
    np.testing.assert_allclose(g[0], want, rtol=1e-12, atol=1e-14)


def test_gm_off_when_every_intensity_is_zero():
    g = np.ones((1, 2, 5))
    on, phi, kick = _gm_run(Disturbance().gm_packed()[None], np.uint64(3), 2, 0.01, 5, g)
    assert not on and phi == 0.0
    np.testing.assert_array_equal(g, 1.0)
