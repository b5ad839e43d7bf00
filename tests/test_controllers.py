"""PPC and backstepping (eqs. 19-28): mapping, P and Q, and the Lyapunov identity."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env import scenario as scn
from auv_formation_env.actuators import ActuatorParams
from auv_formation_env.controllers import ControllerConfig, funnel, mapping, mapping_pq
from auv_formation_env.core import Simulation
from auv_formation_env.disturbances import Disturbance
from auv_formation_env.dynamics import IX_Q, IX_R, IX_U, P_ELL, P_M
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.layout import A_EXIT, A_MAXT
from auv_formation_env.virtual_point import j1_star

PAPER = scn.paper()


@settings(max_examples=200, deadline=None, database=None)
@given(
    up=st.floats(0.2, 6.0),
    lo=st.floats(0.2, 6.0),
    frac=st.floats(-0.95, 0.95),
    dup=st.floats(-2.0, 2.0),
    dlo=st.floats(-2.0, 2.0),
)
def test_p_and_q_equal_finite_differences_of_the_mapping(up, lo, frac, dup, dlo):
    e = frac * (up if frac > 0 else lo)
    p, q = mapping_pq(e, up, lo, dup, dlo)
    h = 1e-6 * min(up - e, lo + e, 1.0)
    dw_de = (mapping(e + h, up, lo) - mapping(e - h, up, lo)) / (2 * h)
    hu = 1e-6 * up
    hl = 1e-6 * lo
    dw_du = (mapping(e, up + hu, lo) - mapping(e, up - hu, lo)) / (2 * hu)
    dw_dl = (mapping(e, up, lo + hl) - mapping(e, up, lo - hl)) / (2 * hl)
    assert p == pytest.approx(dw_de, rel=1e-5)
    assert q == pytest.approx(dw_du * dup + dw_dl * dlo, rel=1e-4, abs=1e-8)


def test_mapping_is_zero_at_zero_and_unbounded_at_the_funnel():
    assert mapping(0.0, 1.0, 2.0) == 0.0
    assert abs(mapping(0.999999, 1.0, 2.0)) > 1e5
    assert abs(mapping(-1.999999, 1.0, 2.0)) > 1e5
    assert mapping(0.5, 1.0, 1.0) > 0 > mapping(-0.5, 1.0, 1.0)


def test_funnel_values():
    v, r = funnel(0.0, 5.1, 0.1, 0.05)
    assert v == pytest.approx(5.1)
    assert r == pytest.approx(-0.05 * 5.0)
    v, _ = funnel(1e4, 5.1, 0.1, 0.05)
    assert v == pytest.approx(0.1)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kind="pid"), "kind"),
        (dict(k1=(0.2, -0.1, 0.1)), "k1"),
        (dict(g_inf=2.0), "g_inf"),
        (dict(decay=0.0), "decay"),
        (dict(clamp=0.7), "clamp"),
        (dict(diff_substeps=0), "diff_substeps"),
        (dict(startup="wait"), "startup"),
        (dict(funnel_start="later"), "funnel_start"),
    ],
)
def test_bad_controller_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        ControllerConfig(**kw)


def test_kernel_w1_and_funnel_match_the_numpy_mapping():
    sim = Simulation(PAPER, estimator=EstimatorConfig(kind="oracle"))
    rec = sim.run(n_steps=2000, record_every=50)
    w1 = mapping(rec.seen[0], rec.upper[0], rec.lower[0])
    np.testing.assert_allclose(rec.w1[0], w1, rtol=1e-12, atol=1e-12)
    # Table 4: 5.1 on the side of the initial error's sign, 1.1 on the other, 0.1 at the end
    e0 = rec.error[0, 0]
    np.testing.assert_allclose(rec.upper[0, 0], np.where(e0 > 0, 5.1, 1.1))
    np.testing.assert_allclose(rec.lower[0, 0], np.where(e0 > 0, 1.1, 5.1))
    up, _ = funnel(rec.t[:, None, None], np.where(e0 > 0, 5.1, 1.1)[None], 0.1, 0.05)
    np.testing.assert_allclose(rec.upper[0], up, rtol=1e-12)


def _nominal(kind: str = "ppc"):
    """True neighbours, no disturbance, no saturation (limits far away)."""
    big = ActuatorParams(u_max=(1e7, 1e7, 1e7))
    sc = PAPER.replace(disturbance=Disturbance.none(), actuators=(big,) * 4)
    return Simulation(
        sc, controller=ControllerConfig(kind=kind), estimator=EstimatorConfig(kind="oracle")
    )


def _lyapunov_terms(rec, sim, kind):
    """V, the ideal rate -W1'K1W1 - W2'K2W2, and the differentiator-error terms, (T,)."""
    prm = sim.prm[0]
    mstar = prm[:, [P_M, P_M + 3, P_M + 4]]  # m11, m_q, m_r
    ell = prm[:, P_ELL]
    k1 = np.array(sim.controller.k1)
    k2 = np.array(sim.controller.k2)
    x = rec.state[0]
    nu = x[..., [IX_U, IX_Q, IX_R]]
    w1 = rec.w1[0]
    w2 = nu - rec.zeta0[0]
    v = 0.5 * (np.sum(w1 * w1, axis=(-1, -2)) + np.sum(mstar * w2 * w2, axis=(-1, -2)))
    ideal = -np.sum(k1 * w1 * w1, axis=(-1, -2)) - np.sum(k2 * w2 * w2, axis=(-1, -2))
    if kind == "ppc":
        p, _ = mapping_pq(rec.seen[0], rec.upper[0], rec.lower[0], 0.0, 0.0)
    else:
        p = np.ones_like(w1)
    b = np.diff(sim.auv_ptr)[None, :, None]
    j1 = j1_star(x[..., :5], ell[None, :])
    # b_i W1' P J1* (zeta0 - zeta): the coupling the differentiator's lag leaves
    lag = np.einsum("tni,tnij,tnj->t", b * p * w1, j1, rec.zeta0[0] - rec.zeta[0])
    return v, ideal, lag


@pytest.mark.parametrize("kind", ["ppc", "backstepping"])
def test_lyapunov_rate_identity_in_the_nominal_closed_loop(kind):
    """dV/dt = -W1'K1W1 - W2'K2W2 + b W1'P J1*(zeta0 - zeta) + W2'M*(zeta0_dot_used - zeta0_dot).

    The last term vanishes in continuous time; in discrete time zeta0_dot_used is the mean
    rate over the step, so it is O(dt). Measured (dt = 0.01 s, t in [0.5, 15] s): the residual is
    at most 0.5% (median 0.02%) of the ideal rate; without the lag term it reaches 7%.
    """
    sim = _nominal(kind)
    rec = sim.run(n_steps=1500, record_every=1)
    v, ideal, lag = _lyapunov_terms(rec, sim, kind)
    dt = sim.dt
    dv = (v[2:] - v[:-2]) / (2 * dt)
    expected = ideal[1:-1] + lag[1:-1]
    sl = slice(50, None)  # the Levant differentiator converges in finite time
    resid = np.abs(dv[sl] - expected[sl])
    scale = np.abs(ideal[1:-1][sl])
    assert np.all(resid <= 0.02 * scale + 1e-6), resid.max()
    # and V decreases: the closed loop is stable
    assert v[-1] < 0.05 * v[0]


def test_ppc_keeps_the_true_error_inside_the_funnel_with_true_neighbours():
    sim = Simulation(PAPER, estimator=EstimatorConfig(kind="oracle"))
    sim.run()
    assert sim.acc[0, :, A_EXIT : A_EXIT + 3].sum() == 0  # funnel exit steps
    assert np.all(sim.acc[0, :, A_MAXT : A_MAXT + 3].max(axis=0) <= np.array([100.0, 50.0, 25.0]))


def test_backstepping_ignores_the_funnel_but_uses_the_same_gains():
    a = Simulation(PAPER, controller=ControllerConfig(kind="backstepping", decay=0.05))
    b = Simulation(PAPER, controller=ControllerConfig(kind="backstepping", decay=0.5))
    a.advance(500)
    b.advance(500)
    # the funnel does not enter backstepping's law (only the metrics' funnel differs)
    np.testing.assert_array_equal(a.state, b.state)
    c = Simulation(PAPER, controller=ControllerConfig(kind="ppc"))
    c.advance(500)
    assert not np.array_equal(a.state, c.state)


def test_eq21_has_one_implementation_and_the_metrics_funnel_is_it():
    """The numpy funnel, the controller's and the metrics' funnel (o_fun, Records.upper/lower)
    all evaluate controllers._eq21."""
    from auv_formation_env import controllers as cn

    assert cn.funnel_bound.py_func is cn._eq21
    cfg = ControllerConfig()
    sim = Simulation(PAPER)
    rec = sim.run(n_steps=2000, record_every=50)
    t = rec.t[:, None, None]
    up, _ = funnel(t, sim.g0_scored[0, :, :, cn.UP], cfg.g_inf, cfg.decay)
    lo, _ = funnel(t, sim.g0_scored[0, :, :, cn.LO], cfg.g_inf, cfg.decay)
    np.testing.assert_allclose(rec.upper[0], up, rtol=1e-14)
    np.testing.assert_allclose(rec.lower[0], lo, rtol=1e-14)
    assert set(np.unique(sim.g0_scored)) == {cfg.g0_small, cfg.g0_large}


def test_kernel_codes_are_the_tables():
    from auv_formation_env import controllers as cn

    assert (cn.CK_NONE, cn.CK_PPC, cn.CK_BACKSTEPPING) == tuple(
        cn.KINDS[k] for k in ("none", "ppc", "backstepping")
    )
    assert (cn.FS_ZERO, cn.FS_FIRST_MESSAGE) == (
        cn.FUNNEL_STARTS["zero"],
        cn.FUNNEL_STARTS["first_message"],
    )
    packed = ControllerConfig(startup="hold", funnel_start="first_message").to_array()
    assert packed[cn.C_HOLD] == cn.SU_HOLD and packed[cn.C_START] == cn.FS_FIRST_MESSAGE


@functools.cache
def _control_finish():
    """``finish(ctl, x, prm, cs) -> u (3,)``: control_finish of AUV 0 of formation 0, compiled
    once (a function compiled inside the test compiled again for each of its examples)."""
    import math

    import numba as nb

    from auv_formation_env import controllers as cn
    from auv_formation_env import dynamics as dyn

    @nb.njit
    def finish(ctl, x, prm, cs):
        u = np.empty(3)
        info = np.empty((1, cn.N_INFO))
        th, ps = x[0, 0, dyn.IX_THETA], x[0, 0, dyn.IX_PSI]
        cn.control_finish(
            ctl, x, prm, 0, 0, math.cos(th), math.sin(th), math.cos(ps), math.sin(ps),
            np.ones(3), 1.0, 0.0, u, info, cs,
        )  # fmt: skip
        return u

    return finish


@pytest.mark.long
@settings(max_examples=60, deadline=None, database=None)
@given(
    nu=st.lists(st.floats(-3.0, 3.0), min_size=5, max_size=5),
    theta=st.floats(-1.4, 1.4),
    lin=st.lists(st.floats(0.0, 50.0), min_size=5, max_size=5),
)
def test_control_laws_c_d_g_are_the_plants(nu, theta, lin):
    """The C* nu*, D* nu* and g* that control_finish writes out (eq. 27) are the plant's rows
    u, q, r of eq. (2) (dynamics._deriv): with W1 = 0 (no feedback), W2 = 0 (zeta_0 = nu*), no
    differentiator rate and alpha = 1, the command is -M* times the unforced acceleration."""
    from auv_formation_env import controllers as cn
    from auv_formation_env import dynamics as dyn

    finish = _control_finish()  # compiled once for every example
    p = dyn.VehicleParams(linear_damping=tuple(lin), gm_l=0.3)
    x = np.concatenate([[1.0, 2.0, 3.0, theta, 0.4], nu])
    cs = np.zeros(cn.CS_SIZE)
    cs[cn.CS_Z0 : cn.CS_Z0 + 3] = x[[dyn.IX_U, dyn.IX_Q, dyn.IX_R]]
    u = finish(ControllerConfig().to_array(), x[None, None], p.to_array()[None, None], cs)
    acc = dyn.rhs_batch(x, np.zeros(3), np.zeros(5), p)[[dyn.IX_U, dyn.IX_Q, dyn.IX_R]]
    m_star = np.array([p.m11, p.m_q, p.m_r])
    scale = 1.0 + np.abs(m_star * acc).max()
    np.testing.assert_allclose(u, -m_star * acc, rtol=1e-12, atol=1e-12 * scale)
