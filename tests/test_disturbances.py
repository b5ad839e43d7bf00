"""The Gauss-Markov step of the kernel (disturbances.gm_step) against its definition."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from auv_formation_env import disturbances as ds
from auv_formation_env.disturbances import Disturbance
from auv_formation_env.rng import formation_keys, normal_pair


@nb.njit
def _gm_run(gm, key, n_auv, phi, kick, n_steps, g):
    for k in range(n_steps):
        for i in range(n_auv):
            ds.gm_step(g, gm, key, 0, i, k, n_auv, phi, kick)


def test_gm_step_is_the_exact_ou_discretisation_of_the_documented_draws():
    d = Disturbance(gm_sigma=(1.0, 2.0, 0.0, 0.5, 3.0), gm_tau=4.0)
    gm = d.gm_packed()[None]
    assert gm[0, ds.GM_TAU] == 4.0
    key = formation_keys(np.array([17]))[0]
    n_auv, dt, n = 3, 0.05, 40
    g0 = np.random.default_rng(0).normal(size=(1, n_auv, 5))
    g = g0.copy()
    phi = math.exp(-dt / gm[0, ds.GM_TAU])
    _gm_run(gm, key, n_auv, phi, math.sqrt(1.0 - phi * phi), n, g)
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
