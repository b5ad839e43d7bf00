"""Tests of auv_formation_env.virtual_point: eqs. (3)-(4) with the J2* fix of docs/model.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env import dynamics as dyn
from auv_formation_env import virtual_point as vp

HSET = settings(max_examples=60, deadline=None, database=None)

angle = st.floats(-3.0, 3.0, allow_nan=False)
pitch = st.floats(-1.4, 1.4, allow_nan=False)
ell_s = st.floats(0.1, 5.0, allow_nan=False)
pos = st.floats(-100.0, 100.0, allow_nan=False)
vel = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def states(draw):
    eta = [draw(pos), draw(pos), draw(pos), draw(pitch), draw(angle)]
    nu = [draw(vel) for _ in range(5)]
    return np.array(eta + nu)


def test_point_at_level_attitude():
    eta = np.array([1.0, 2.0, 3.0, 0.0, 0.0])
    np.testing.assert_allclose(vp.point(eta, 1.58), [2.58, 2.0, 3.0])
    # Pitch nose-up (theta > 0) raises the point (NED: z decreases); yaw turns it in the plane.
    eta = np.array([0.0, 0.0, 0.0, math.pi / 2, 0.0])
    np.testing.assert_allclose(vp.point(eta, 2.0), [0.0, 0.0, -2.0], atol=1e-15)
    eta = np.array([0.0, 0.0, 0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(vp.point(eta, 2.0), [0.0, 2.0, 0.0], atol=1e-15)


def test_point_is_ell_ahead_of_the_centre_of_mass():
    rng = np.random.default_rng(3)
    eta = rng.normal(size=(50, 5))
    ell = rng.uniform(0.5, 3.0, size=50)
    np.testing.assert_allclose(np.linalg.norm(vp.point(eta, ell) - eta[:, :3], axis=-1), ell)


def test_per_auv_ell_broadcasts():
    rng = np.random.default_rng(4)
    eta = rng.normal(size=(4, 5))
    ell = np.array([0.5, 1.0, 1.58, 3.0])
    batched = vp.point(eta, ell)
    for k in range(4):
        np.testing.assert_array_equal(batched[k], vp.point(eta[k], ell[k]))


@HSET
@given(angle, angle, ell_s)
def test_det_j1_star_is_ell_squared(theta, psi, ell):
    j = vp.j1_star(np.array([0.0, 0.0, 0.0, theta, psi]), ell)
    assert np.linalg.det(j) == pytest.approx(ell**2, rel=1e-9)


@HSET
@given(angle, angle, ell_s)
def test_j1_star_columns_orthogonal_with_norms_1_ell_ell(theta, psi, ell):
    j = vp.j1_star(np.array([0.0, 0.0, 0.0, theta, psi]), ell)
    np.testing.assert_allclose(j.T @ j, np.diag([1.0, ell**2, ell**2]), atol=1e-12 * (1 + ell**2))


def test_j2_star_third_entry_is_w_cos_theta():
    """docs/model.md: the paper's w cos(psi) is a typo for w cos(theta)."""
    eta = np.array([0.0, 0.0, 0.0, 0.4, 1.2])
    nu = np.array([0.0, 0.0, 2.0, 0.0, 0.0])
    assert vp.j2_star(eta, nu)[2] == pytest.approx(2.0 * math.cos(0.4))


def _fd_along_direction(eta, eta_dot, ell, h=1e-5):
    return (vp.point(eta + h * eta_dot, ell) - vp.point(eta - h * eta_dot, ell)) / (2 * h)


@HSET
@given(states(), ell_s)
def test_rate_equals_finite_difference_for_random_states(x, ell):
    eta, nu = x[:5], x[5:]
    eta_dot = dyn.kinematics_matrix(eta) @ nu
    fd = _fd_along_direction(eta, eta_dot, ell)
    rate = vp.j1_star(eta, ell) @ nu[[0, 3, 4]] + vp.j2_star(eta, nu)
    np.testing.assert_allclose(rate, fd, atol=1e-6)
    np.testing.assert_allclose(vp.point_rate(x, ell), rate, rtol=1e-13, atol=1e-13)


def test_rate_equals_finite_difference_along_rk4_trajectory():
    """y_dot = J1* nu* + J2* against central differences of H(eta(t)) along dynamics.step."""
    p = dyn.VehicleParams.paper()
    x = np.array([3.0, -2.0, 1.0, 0.2, 0.5, 0.5, 0.2, -0.1, 0.05, 0.1])
    tau = np.array([80.0, 15.0, -8.0])
    dist = np.array([1.3, -0.9, 0.5, 1.0, -2.0])
    h = 1e-3
    xs = [x]
    for _ in range(5000):  # 5 s
        xs.append(dyn.step(xs[-1], tau, dist, h, p))
    xs = np.array(xs)
    ys = vp.point(xs[:, :5], p.ell)
    fd = (ys[2:] - ys[:-2]) / (2 * h)
    rate = vp.point_rate(xs[1:-1], p.ell)
    np.testing.assert_allclose(rate, fd, atol=1e-5)
    # The trajectory really turns and pitches (J1*'s angle terms matter).
    assert np.ptp(xs[:, 3]) > 0.1 and np.ptp(xs[:, 4]) > 0.1
    assert np.max(np.abs(rate)) > 0.5


@HSET
@given(states(), ell_s)
def test_point_kernel_equals_numpy(x, ell):
    y = np.empty(3)
    ydot = np.empty(3)
    vp.point_kernel(np.ascontiguousarray(x), float(ell), y, ydot)
    np.testing.assert_allclose(y, vp.point(x[:5], ell), rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(ydot, vp.point_rate(x, ell), rtol=1e-13, atol=1e-13)


def test_batched_shapes():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 4, 10))
    assert vp.point(x[..., :5]).shape == (3, 4, 3)
    assert vp.j1_star(x[..., :5]).shape == (3, 4, 3, 3)
    assert vp.j2_star(x[..., :5], x[..., 5:]).shape == (3, 4, 3)
    rates = vp.point_rate(x)
    assert rates.shape == (3, 4, 3)
    np.testing.assert_allclose(rates[1, 2], vp.point_rate(x[1, 2]), rtol=1e-15)
