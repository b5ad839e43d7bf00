"""Tests of auv_formation_env.dynamics: eqs. (1)-(2) with the corrections of docs/model.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env import dynamics as dyn
from auv_formation_env.dynamics import VehicleParams

HSET = settings(max_examples=60, deadline=None, database=None)

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
nu_strategy = st.lists(finite, min_size=5, max_size=5).map(np.array)

UNDAMPED = {"x_u": 0.0, "y_v": 0.0, "z_w": 0.0, "m_qq": 0.0, "n_r": 0.0}


def undamped(**kw) -> VehicleParams:
    """The paper's vehicle with every damping coefficient zero (linear damping is zero too)."""
    return VehicleParams(**UNDAMPED, **kw)


def total_energy(x: np.ndarray, p: VehicleParams) -> float:
    return float(dyn.kinetic_energy(x, p) + dyn.potential_energy(x, p))


def simulate(x0, tau, dist, p, dt, n_steps):
    xs = [np.asarray(x0, dtype=float)]
    for _ in range(n_steps):
        xs.append(dyn.step(xs[-1], tau, dist, dt, p))
    return np.array(xs)


# --------------------------------------------------------------------------- parameters


def test_paper_params_match_tables():
    p = VehicleParams.paper()
    assert p == VehicleParams()
    np.testing.assert_array_equal(p.mass_matrix_diag, [188.0, 263.0, 263.0, 271.0, 271.0])
    assert (p.x_u, p.y_v, p.z_w, p.m_qq, p.n_r) == (16.65, 149.68, 142.23, 220.92, 252.83)
    assert p.linear_damping == (0.0,) * 5
    assert p.ell == 1.58
    # rho g nabla GM_L with nabla = m / rho: 183 * 9.81 * 0.0217 = 38.96 N m.
    assert p.restoring == pytest.approx(183 * 9.81 * 0.0217)
    assert p.restoring == pytest.approx(38.96, rel=1e-3)


def test_to_array_layout():
    p = VehicleParams(linear_damping=(1.0, 2.0, 3.0, 4.0, 5.0), ell=2.0)
    row = p.to_array()
    assert row.shape == (dyn.N_PARAM,)
    np.testing.assert_array_equal(row[0:5], p.mass_matrix_diag)
    np.testing.assert_array_equal(row[5:10], [16.65, 149.68, 142.23, 220.92, 252.83])
    np.testing.assert_array_equal(row[10:15], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert row[15] == p.restoring
    assert row[16] == 2.0


def test_pack_params_forms():
    p = VehicleParams.paper()
    q = VehicleParams(m11=300.0)
    assert dyn.pack_params(p, 3).shape == (3, dyn.N_PARAM)
    packed = dyn.pack_params([p, q])
    np.testing.assert_array_equal(packed[1], q.to_array())
    np.testing.assert_array_equal(dyn.pack_params(packed), packed)


# --------------------------------------------------------------------------- structure


@HSET
@given(nu_strategy)
def test_coriolis_is_skew_symmetric(nu):
    c = dyn.coriolis_matrix(nu)
    np.testing.assert_array_equal(c, -np.swapaxes(c, -1, -2))
    assert abs(nu @ c @ nu) <= 1e-9 * (1.0 + float(nu @ nu)) * 300.0


@HSET
@given(nu_strategy)
def test_coriolis_rows_match_model_notes(nu):
    p = VehicleParams.paper()
    u, v, w, q, r = nu
    expected = [
        p.m33 * w * q - p.m22 * v * r,
        p.m11 * u * r,
        -p.m11 * u * q,
        (p.m11 - p.m33) * u * w,
        (p.m22 - p.m11) * u * v,
    ]
    np.testing.assert_allclose(dyn.coriolis_matrix(nu, p) @ nu, expected, rtol=1e-12, atol=1e-9)


def test_coriolis_batched_shape():
    nu = np.random.default_rng(0).normal(size=(4, 3, 5))
    c = dyn.coriolis_matrix(nu)
    assert c.shape == (4, 3, 5, 5)
    np.testing.assert_array_equal(c[2, 1], dyn.coriolis_matrix(nu[2, 1]))


@HSET
@given(
    st.lists(finite, min_size=5, max_size=5),
    st.lists(finite, min_size=5, max_size=5),
    st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3),
    st.lists(st.floats(-5.0, 5.0), min_size=5, max_size=5),
)
def test_rhs_equals_matrix_form(eta, nu, tau, dist):
    """eta_dot = J(eta) nu and M nu_dot = T + Delta - C nu - D nu - g, from the matrix helpers."""
    eta = np.array(eta)
    eta[3] = np.clip(eta[3], -1.4, 1.4)
    nu = np.array(nu)
    tau, dist = np.array(tau), np.array(dist)
    p = VehicleParams(linear_damping=(1.0, 2.0, 3.0, 4.0, 5.0))
    x = np.concatenate([eta, nu])
    out = dyn.rhs_batch(x, tau, dist, p)
    np.testing.assert_allclose(out[:5], dyn.kinematics_matrix(eta) @ nu, rtol=1e-12, atol=1e-12)
    d = np.array([p.x_u, p.y_v, p.z_w, p.m_qq, p.n_r]) * abs(nu[0]) + np.array(p.linear_damping)
    g = np.array([0.0, 0.0, 0.0, p.restoring * math.sin(eta[3]), 0.0])
    force = np.array([tau[0], 0.0, 0.0, tau[1], tau[2]]) + dist
    nu_dot = (force - dyn.coriolis_matrix(nu, p) @ nu - d * nu - g) / p.mass_matrix_diag
    np.testing.assert_allclose(out[5:], nu_dot, rtol=1e-10, atol=1e-10)


def test_kinematics_matrix_entries():
    eta = np.array([1.0, 2.0, 3.0, 0.3, -0.7])
    j = dyn.kinematics_matrix(eta)
    th, ps = 0.3, -0.7
    assert j[4, 4] == pytest.approx(1.0 / math.cos(th))
    assert j[3, 3] == 1.0
    np.testing.assert_allclose(
        j[:3, :3],
        [
            [math.cos(th) * math.cos(ps), -math.sin(ps), math.sin(th) * math.cos(ps)],
            [math.cos(th) * math.sin(ps), math.cos(ps), math.sin(ps) * math.sin(th)],
            [-math.sin(th), 0.0, math.cos(th)],
        ],
    )
    # The translational block is a rotation (orthonormal, det 1).
    np.testing.assert_allclose(j[:3, :3] @ j[:3, :3].T, np.eye(3), atol=1e-14)
    assert np.linalg.det(j[:3, :3]) == pytest.approx(1.0)


def test_energy_functions():
    p = VehicleParams.paper()
    x = np.array([0, 0, 0, 0.4, 0, 1.0, -2.0, 0.5, 0.3, -0.1])
    assert dyn.kinetic_energy(x, p) == pytest.approx(
        0.5 * (188 * 1.0 + 263 * 4.0 + 263 * 0.25 + 271 * 0.09 + 271 * 0.01)
    )
    assert dyn.potential_energy(x, p) == pytest.approx(p.restoring * (1 - math.cos(0.4)))
    # Its theta-gradient is the restoring moment of g(theta).
    h = 1e-6
    xp, xm = x.copy(), x.copy()
    xp[3] += h
    xm[3] -= h
    grad = (dyn.potential_energy(xp, p) - dyn.potential_energy(xm, p)) / (2 * h)
    assert grad == pytest.approx(p.restoring * math.sin(0.4), rel=1e-8)


# --------------------------------------------------------------------------- known numbers


def test_restoring_moment_in_pitch_equation():
    x = np.zeros(10)
    x[3] = 0.3
    out = dyn.rhs_batch(x, np.zeros(3))
    expected = -38.96 * math.sin(0.3) / 271.0
    assert out[8] == pytest.approx(expected, rel=1e-3)
    # Nothing else moves from rest except through the restoring moment.
    np.testing.assert_array_equal(np.delete(out, 8), np.zeros(9))


@pytest.mark.parametrize("t1", [100.0, -37.5, 1.0])
def test_pure_surge_force_from_rest(t1):
    out = dyn.rhs_batch(np.zeros(10), np.array([t1, 0.0, 0.0]))
    assert out[5] == pytest.approx(t1 / 188.0, rel=1e-14)
    np.testing.assert_array_equal(np.delete(out, 5), np.zeros(9))


def test_pitch_and_yaw_moments_from_rest():
    out = dyn.rhs_batch(np.zeros(10), np.array([0.0, 50.0, -25.0]))
    assert out[8] == pytest.approx(50.0 / 271.0)
    assert out[9] == pytest.approx(-25.0 / 271.0)


def test_disturbance_acts_on_all_five_body_channels():
    dist = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    out = dyn.rhs_batch(np.zeros(10), np.zeros(3), dist)
    np.testing.assert_allclose(out[5:], dist / np.array([188.0, 263.0, 263.0, 271.0, 271.0]))


def test_damping_is_dissipative_and_proportional_to_surge_speed():
    p = VehicleParams.paper()
    x = np.zeros(10)
    x[5] = 2.0
    out = dyn.rhs_batch(x, np.zeros(3), None, p)
    assert out[5] == pytest.approx(-16.65 * 2.0 * 2.0 / 188.0)
    # At u = 0 nothing damps the other channels (the literal default).
    x = np.zeros(10)
    x[6:] = [0.5, 0.5, 0.1, 0.1]
    out = dyn.rhs_batch(x, np.zeros(3), None, p)
    np.testing.assert_array_equal(out[5:], np.zeros(5))
    # The optional linear damping does.
    out = dyn.rhs_batch(x, np.zeros(3), None, VehicleParams(linear_damping=(1, 2, 3, 4, 5)))
    np.testing.assert_allclose(out[6:], -np.array([2, 3, 4, 5]) * x[6:] / [263, 263, 271, 271])


# --------------------------------------------------------------------------- energy


def test_kinetic_energy_conserved_without_damping_input_or_restoring():
    p = undamped(gm_l=0.0)
    x0 = np.array([0, 0, 0, 0.05, 0, 0.8, 0.3, -0.2, 0.02, 0.05])
    xs = simulate(x0, np.zeros(3), None, p, 0.01, 2000)  # 20 s
    ke = dyn.kinetic_energy(xs, p)
    assert np.all(np.isfinite(xs))
    assert np.max(np.abs(ke - ke[0])) / ke[0] < 1e-9
    # The motion is not trivial: energy moves between channels.
    assert np.ptp(xs[:, 5]) > 1e-3 and np.ptp(xs[:, 9]) > 1e-3


def test_total_energy_conserved_with_restoring():
    p = undamped()
    x0 = np.array([0, 0, 0, 0.2, 0, 0.8, 0.3, -0.2, 0.05, 0.05])
    xs = simulate(x0, np.zeros(3), None, p, 0.01, 2000)
    e = np.array([total_energy(x, p) for x in xs])
    pe = dyn.potential_energy(xs, p)
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-9
    # Energy does flow between kinetic and potential (the restoring term is active).
    assert np.ptp(pe) > 0.1 * pe[0]


def test_energy_decreases_monotonically_with_damping():
    p = VehicleParams.paper()
    x0 = np.array([0, 0, 0, 0.2, 0.1, 1.5, 0.3, -0.2, 0.05, 0.1])
    xs = simulate(x0, np.zeros(3), None, p, 0.01, 2000)
    e = np.array([total_energy(x, p) for x in xs])
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < 0.5 * e[0]


def test_linear_damping_alone_dissipates():
    p = undamped(linear_damping=(5.0, 5.0, 5.0, 5.0, 5.0))
    x0 = np.array([0, 0, 0, 0.2, 0.1, 0.0, 0.3, -0.2, 0.05, 0.1])
    xs = simulate(x0, np.zeros(3), None, p, 0.01, 1000)
    e = np.array([total_energy(x, p) for x in xs])
    assert np.all(np.diff(e) < 0.0)


# --------------------------------------------------------------------------- integrator


def test_rk4_converges_at_order_four():
    p = VehicleParams(linear_damping=(1.0, 2.0, 3.0, 4.0, 5.0))
    x0 = np.array([1.0, -2.0, 0.5, 0.1, 0.2, 1.0, 0.2, -0.1, 0.05, 0.1])
    tau = np.array([60.0, 10.0, -5.0])
    dist = np.array([1.3, -0.9, 0.5, 1.0, -2.0])
    horizon = 4.0
    ref = dyn.step(x0, tau, dist, horizon, p, substeps=2**14)
    errors = []
    for dt in (0.1, 0.05, 0.025):
        n = int(round(horizon / dt))
        errors.append(np.max(np.abs(dyn.step(x0, tau, dist, horizon, p, substeps=n) - ref)))
    r1, r2 = errors[0] / errors[1], errors[1] / errors[2]
    assert 12.0 < r1 < 20.0, errors
    assert 12.0 < r2 < 20.0, errors
    assert errors[2] < 1e-6


@pytest.mark.parametrize("d", [0.0, 1e-9, -3e-4, 0.02, -0.07, 0.1, -0.1, 0.1000001, 0.4, -2.5])
def test_rotate_is_the_angle_addition(d):
    """cos/sin of a + d from those of a: Taylor to d^7 for |d| <= 0.1 (error < 3e-13), libm
    beyond."""
    tol = 3e-13 if abs(d) <= 0.1 else 1e-15
    cd, sd = dyn.cis(d)
    assert abs(cd - math.cos(d)) < tol + 1e-16 and abs(sd - math.sin(d)) < tol + 1e-16
    for a in (-1.3, 0.0, 0.4, 2.9):
        c, s = dyn.rotate(math.cos(a), math.sin(a), d)
        assert abs(c - math.cos(a + d)) < tol + 1e-16 and abs(s - math.sin(a + d)) < tol + 1e-16


def test_rk4_step_matches_numpy_rk4_with_libm_trig():
    """The stages' trig by rotation changes a step by rounding only."""
    p = VehicleParams(linear_damping=(1.0, 2.0, 3.0, 4.0, 5.0))
    x = np.array([1.0, -2.0, 0.5, 0.3, -2.0, 1.4, 0.2, -0.1, 0.6, -0.9])
    tau = np.array([80.0, 20.0, -15.0])
    dist = np.array([1.3, -0.9, 0.5, 1.0, -2.0])
    for dt in (0.01, 0.1, 0.5):

        def f(y):
            return dyn.rhs_batch(y, tau, dist, p)

        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        want = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(dyn.step(x, tau, dist, dt, p), want, rtol=1e-12, atol=1e-12)


def test_substeps_equal_repeated_steps():
    x0 = np.array([0, 0, 0, 0.1, 0.2, 1.0, 0.2, -0.1, 0.05, 0.1])
    tau, dist = np.array([60.0, 10.0, -5.0]), np.array([1.3, -0.9, 0.5, 1.0, -2.0])
    a = dyn.step(x0, tau, dist, 0.4, substeps=4)
    b = x0
    for _ in range(4):
        b = dyn.step(b, tau, dist, 0.1)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)


def test_step_returns_new_array():
    x0 = np.zeros(10)
    x1 = dyn.step(x0, np.array([100.0, 0, 0]), None, 0.1)
    assert x1 is not x0
    np.testing.assert_array_equal(x0, np.zeros(10))
    assert x1[5] > 0.0 and x1[0] > 0.0


# --------------------------------------------------------------------------- fleets and batches


def test_heterogeneous_fleet_gives_per_auv_results():
    fleet = [VehicleParams(), VehicleParams(m11=300.0), VehicleParams(m_q=500.0, gm_l=0.05)]
    x = np.zeros((3, 10))
    x[:, 3] = 0.3
    tau = np.array([100.0, 0.0, 0.0])
    out = dyn.rhs_batch(x, tau, None, fleet)
    np.testing.assert_allclose(out[:, 5], [100 / 188, 100 / 300, 100 / 188])
    np.testing.assert_allclose(
        out[:, 8], [-fleet[k].restoring * math.sin(0.3) / fleet[k].m_q for k in range(3)]
    )
    stepped = dyn.step(x, tau, None, 0.5, fleet, substeps=5)
    for k in range(3):
        np.testing.assert_array_equal(out[k], dyn.rhs_batch(x[k], tau, None, fleet[k]))
        np.testing.assert_array_equal(stepped[k], dyn.step(x[k], tau, None, 0.5, fleet[k], 5))
    assert len({stepped[k, 5] for k in range(3)}) == 3


def test_batched_equals_flattened_bit_for_bit():
    rng = np.random.default_rng(1)
    b, n = 5, 3
    x = rng.normal(size=(b, n, 10)) * 0.5
    tau = rng.normal(size=(b, n, 3)) * 30.0
    dist = rng.normal(size=(b, n, 5))
    fleet = [VehicleParams(), VehicleParams(m11=250.0), VehicleParams(linear_damping=(1,) * 5)]
    out = dyn.step(x, tau, dist, 0.05, fleet, substeps=3)
    assert out.shape == (b, n, 10)
    packed = np.tile(dyn.pack_params(fleet), (b, 1))
    flat = dyn.step(x.reshape(-1, 10), tau.reshape(-1, 3), dist.reshape(-1, 5), 0.05, packed, 3)
    np.testing.assert_array_equal(out.reshape(-1, 10), flat)
    rb = dyn.rhs_batch(x, tau, dist, fleet)
    rf = dyn.rhs_batch(x.reshape(-1, 10), tau.reshape(-1, 3), dist.reshape(-1, 5), packed)
    np.testing.assert_array_equal(rb.reshape(-1, 10), rf)
    # And each element equals its own single-AUV call.
    for i in range(b):
        for k in range(n):
            single = dyn.step(x[i, k], tau[i, k], dist[i, k], 0.05, fleet[k], substeps=3)
            np.testing.assert_array_equal(out[i, k], single)


def test_inputs_broadcast_over_the_batch():
    x = np.zeros((2, 4, 10))
    out = dyn.rhs_batch(x, np.array([94.0, 0.0, 0.0]), np.zeros(5))
    assert out.shape == (2, 4, 10)
    np.testing.assert_allclose(out[..., 5], 0.5)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "state, tau, dist, params, match",
    [
        (np.zeros((4, 9)), np.zeros(3), None, None, "state"),
        (np.zeros(()), np.zeros(3), None, None, "state"),
        (np.zeros((4, 10)), np.zeros((4, 2)), None, None, "tau"),
        (np.zeros((4, 10)), np.zeros(3), np.zeros((4, 4)), None, "disturbance"),
        (np.zeros((4, 10)), np.zeros((3, 3)), None, None, "broadcast"),
        (np.zeros((4, 10)), np.zeros(3), None, [VehicleParams()] * 3, "3 VehicleParams for 4"),
        (np.zeros((4, 10)), np.zeros(3), None, [], "empty"),
        (np.zeros((4, 10)), np.zeros(3), None, np.zeros((4, 5)), "last dimension"),
    ],
)
def test_wrong_shapes_raise(state, tau, dist, params, match):
    for fn in (
        lambda: dyn.rhs_batch(state, tau, dist, params),
        lambda: dyn.step(state, tau, dist, 0.01, params),
    ):
        with pytest.raises(ValueError, match=match):
            fn()


@pytest.mark.parametrize("where", ["state", "tau", "disturbance"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs_raise(where, bad):
    x, tau, dist = np.zeros((2, 10)), np.zeros((2, 3)), np.zeros((2, 5))
    {"state": x, "tau": tau, "disturbance": dist}[where][1, 2] = bad
    with pytest.raises(ValueError, match=f"{where} contains NaN or inf"):
        dyn.step(x, tau, dist, 0.01)
    with pytest.raises(ValueError, match=f"{where} contains NaN or inf"):
        dyn.rhs_batch(x, tau, dist)


@pytest.mark.parametrize("name", ["mass", "m11", "m22", "m33", "m_q", "m_r", "ell", "rho"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_non_positive_masses_raise(name, value):
    with pytest.raises(ValueError, match=f"'{name}'"):
        VehicleParams(**{name: value})


@pytest.mark.parametrize("name", ["x_u", "n_r", "gm_l"])
def test_negative_damping_raises(name):
    with pytest.raises(ValueError, match=f"'{name}'"):
        VehicleParams(**{name: -0.1})


def test_bad_linear_damping_raises():
    with pytest.raises(ValueError, match="linear_damping"):
        VehicleParams(linear_damping=(1.0, 2.0))
    with pytest.raises(ValueError, match="linear_damping"):
        VehicleParams(linear_damping=(1.0, 2.0, -3.0, 0.0, 0.0))


@pytest.mark.parametrize("col, name", [(0, "m11"), (1, "m22"), (3, "m_q")])
def test_packed_params_with_non_positive_mass_raise(col, name):
    packed = dyn.pack_params(VehicleParams(), 2)
    packed[1, col] = 0.0
    with pytest.raises(ValueError, match=name):
        dyn.step(np.zeros((2, 10)), np.zeros(3), None, 0.01, packed)


def test_packed_params_with_nan_raise():
    packed = dyn.pack_params(VehicleParams(), 2)
    packed[0, 7] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        dyn.rhs_batch(np.zeros((2, 10)), np.zeros(3), None, packed)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_bad_dt_raises(dt):
    with pytest.raises(ValueError, match="dt"):
        dyn.step(np.zeros(10), np.zeros(3), None, dt)


def test_bad_substeps_raises():
    with pytest.raises(ValueError, match="substeps"):
        dyn.step(np.zeros(10), np.zeros(3), None, 0.01, substeps=0)


#: The actuated channels (surge, pitch, yaw) in nu = (u, v, w, q, r) and in the disturbance.
NU_ACT = [dyn.IX_U - dyn.IX_U, dyn.IX_Q - dyn.IX_U, dyn.IX_R - dyn.IX_U]


@HSET
@given(nu_strategy, st.floats(-1.4, 1.4))
def test_actuated_terms_are_the_rows_of_c_nu_d_nu_and_g(nu, theta):
    """The plant's and the control law's C*, D*, g* (one function) against the numpy C(nu)
    and the damping and restoring of VehicleParams."""
    p = VehicleParams(linear_damping=(1.0, 2.0, 3.0, 4.0, 5.0))
    row = p.to_array()
    got = dyn.actuated_terms(
        *nu, math.sin(theta), *row[dyn.P_M : dyn.P_M + 3], row[dyn.P_DQ], row[dyn.P_DQ + 3],
        row[dyn.P_DQ + 4], row[dyn.P_DL], row[dyn.P_DL + 3], row[dyn.P_DL + 4], row[dyn.P_WGM],
    )  # fmt: skip
    c_nu = dyn.coriolis_matrix(nu, p) @ nu
    d_diag = np.array([p.x_u, p.y_v, p.z_w, p.m_qq, p.n_r]) * abs(nu[0]) + p.linear_damping
    d_nu = d_diag * nu
    scale = 1.0 + np.abs(c_nu).max() + np.abs(d_nu).max()
    np.testing.assert_allclose(got[:3], c_nu[NU_ACT], rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(got[3:6], d_nu[NU_ACT], rtol=1e-12, atol=1e-12 * scale)
    assert got[6] == pytest.approx(p.restoring * math.sin(theta), rel=1e-14, abs=1e-300)


@HSET
@given(nu_strategy, st.floats(-1.4, 1.4), st.lists(finite, min_size=3, max_size=3))
def test_the_control_laws_c_d_g_are_the_plants(nu, theta, tau):
    """controllers.control_finish's C*, D*, g* (dynamics.actuated_terms) against the plant's
    own rows in _deriv: the accelerations of rhs equal (T + Delta - C* - D* - g*) / M*."""
    p = VehicleParams(linear_damping=(1.0, 2.0, 3.0, 4.0, 5.0), gm_l=0.3)
    row = p.to_array()
    x = np.concatenate([[1.0, 2.0, 3.0, theta, 0.4], nu])
    dist = np.array([0.5, -0.2, 0.1, 0.3, -0.4])
    acc = dyn.rhs_batch(x, np.array(tau) * 50.0, dist, p)[[dyn.IX_U, dyn.IX_Q, dyn.IX_R]]
    c_u, c_q, c_r, d_u, d_q, d_r, g_q = dyn.actuated_terms(
        *nu, math.sin(theta), *row[dyn.P_M : dyn.P_M + 3], row[dyn.P_DQ], row[dyn.P_DQ + 3],
        row[dyn.P_DQ + 4], row[dyn.P_DL], row[dyn.P_DL + 3], row[dyn.P_DL + 4], row[dyn.P_WGM],
    )  # fmt: skip
    f = np.array(tau) * 50.0 + dist[NU_ACT]
    want = (f - np.array([c_u, c_q + g_q, c_r]) - np.array([d_u, d_q, d_r])) / row[
        [dyn.P_M, dyn.P_M + 3, dyn.P_M + 4]
    ]
    scale = 1.0 + np.abs([c_u, c_q, c_r, d_u, d_q, d_r, g_q, *f]).max() / row[dyn.P_M]
    np.testing.assert_allclose(acc, want, rtol=1e-12, atol=1e-13 * scale)
