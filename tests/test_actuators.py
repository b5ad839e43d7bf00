"""Tests of auv_formation_env.actuators: hard saturation (eq. 6) and the dead-zone model (7-8)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env import actuators as act
from auv_formation_env.actuators import ActuatorParams

HSET = settings(max_examples=60, deadline=None, database=None)

U_MAX = np.array([100.0, 50.0, 25.0])
E = np.array([200.0, 100.0, 50.0])
MU = np.array([0.005, 0.01, 0.02])


def grid(n=200001, scale=1.5):
    """A fine grid per channel over [-scale E, scale E], containing 0 and +-E exactly."""
    g = np.linspace(-scale, scale, n)
    g = np.union1d(g, [-1.0, 0.0, 1.0])
    return g[:, None] * E[None, :]


def test_paper_params():
    p = ActuatorParams.paper()
    assert p.u_max == (100.0, 50.0, 25.0)
    assert p.model == "saturation"
    assert p.horizon == (200.0, 100.0, 50.0)
    np.testing.assert_array_equal(p.alpha, np.ones(3))
    d = ActuatorParams(model="deadzone")
    np.testing.assert_allclose(d.mu, MU, rtol=1e-15)
    np.testing.assert_allclose(d.alpha, np.ones(3), rtol=1e-15)  # alpha = mu E = 1


def test_saturation_clips_at_limits():
    u = np.array([[150.0, -70.0, 30.0], [-1000.0, 49.0, -25.0], [99.9, 50.0, -25.1]])
    out = act.saturate(u, U_MAX)
    np.testing.assert_array_equal(
        out, [[100.0, -50.0, 25.0], [-100.0, 49.0, -25.0], [99.9, 50.0, -25.0]]
    )
    np.testing.assert_array_equal(act.apply(u, ActuatorParams()), out)
    big = act.saturate(grid(2001, 10.0), U_MAX)
    np.testing.assert_array_equal(np.max(big, axis=0), U_MAX)
    np.testing.assert_array_equal(np.min(big, axis=0), -U_MAX)


def test_deadzone_is_quadratic_on_zero_to_e():
    u = np.linspace(0.0, 1.0, 1001)[:, None] * E
    h = act.deadzone(u, U_MAX, E)
    np.testing.assert_allclose(h, u - MU * u**2 / 2, rtol=1e-13, atol=1e-12)
    # Small-signal gain alpha = 1: h(u) ~ u near 0.
    np.testing.assert_allclose(act.deadzone(np.full(3, 1e-6), U_MAX, E), 1e-6, rtol=1e-6)


def test_deadzone_saturates_exactly_beyond_e():
    u = np.array([1.0, 1.0 + 1e-12, 1.01, 2.0, 10.0, 1e6])[:, None] * E
    h = act.deadzone(u, U_MAX, E)
    np.testing.assert_array_equal(h, np.broadcast_to(U_MAX, h.shape))
    np.testing.assert_array_equal(act.deadzone(-u, U_MAX, E), -np.broadcast_to(U_MAX, h.shape))


def test_deadzone_continuous_on_fine_grid_including_at_e():
    u = grid()
    h = act.deadzone(u, U_MAX, E)
    du = np.diff(u, axis=0)
    dh = np.diff(h, axis=0)
    # Lipschitz with constant alpha = 1: no jumps anywhere, in particular not at 0 or +-E.
    assert np.all(np.abs(dh) <= du * (1 + 1e-9) + 1e-12)
    for c in range(3):
        eps = 1e-9 * E[c]
        left = act.deadzone(np.full(3, E[c] - eps), U_MAX, E)[c]
        right = act.deadzone(np.full(3, E[c] + eps), U_MAX, E)[c]
        assert abs(left - right) < 1e-8
        assert abs(act.deadzone(np.full(3, eps), U_MAX, E)[c]) < 2 * eps


def test_deadzone_is_odd_and_monotone():
    u = grid()
    h = act.deadzone(u, U_MAX, E)
    np.testing.assert_array_equal(act.deadzone(-u, U_MAX, E), -h)
    assert np.all(np.diff(h, axis=0) >= 0.0)
    assert np.all(np.abs(h) <= U_MAX)
    assert np.all(act.deadzone(np.zeros(3), U_MAX, E) == 0.0)


def test_deadzone_matches_integral_definition():
    """h(u) = alpha u - int_0^E l(eps) dz_eps(u) d eps with l = mu on [0, E), eqs. (7)-(8)."""
    eps = (np.arange(20000) + 0.5) / 20000  # midpoints of [0, 1], times E
    for c in range(3):
        e, mu = E[c], MU[c]
        for u in (-2.5 * e, -0.7 * e, -0.1 * e, 0.0, 0.3 * e, 0.99 * e, 1.7 * e):
            ep = eps * e
            dz = np.maximum(u - ep, np.minimum(0.0, u + ep))
            h_int = mu * e * u - np.sum(mu * dz) * (e / eps.size)
            u_vec = np.zeros(3)
            u_vec[c] = u
            assert act.deadzone(u_vec, U_MAX, E)[c] == pytest.approx(h_int, abs=1e-6 * e)


@HSET
@given(
    st.lists(st.floats(0.1, 500.0), min_size=3, max_size=3),
    st.lists(st.floats(0.1, 1000.0), min_size=3, max_size=3),
)
def test_deadzone_never_exceeds_the_limit(u_max, horizon):
    u_max, horizon = np.array(u_max), np.array(horizon)
    u = np.concatenate([np.linspace(-3, 3, 601)[:, None] * horizon, [horizon, 2 * horizon]])
    h = act.deadzone(u, u_max, horizon)
    assert np.all(np.abs(h) <= u_max)
    np.testing.assert_array_equal(act.deadzone(horizon, u_max, horizon), u_max)
    p = ActuatorParams(u_max=tuple(u_max), model="deadzone", horizon=tuple(horizon))
    out = np.empty(3)
    packed = p.to_array()[None, None]
    for row in u[::37]:
        act.apply_kernel(np.ascontiguousarray(row), packed, 0, 0, out)
        assert np.all(np.abs(out) <= u_max)


@pytest.mark.parametrize("model", ["saturation", "deadzone"])
def test_apply_kernel_equals_numpy(model):
    p = ActuatorParams(model=model)
    packed = p.to_array()
    assert packed.shape == (act.N_ACT,)
    # the kernel's layout: (B, N, N_ACT), AUV 1 of formation 1 here
    table = np.zeros((2, 3, act.N_ACT))
    table[1, 1] = packed
    u = np.concatenate([grid(4001, 2.0), np.random.default_rng(0).normal(size=(500, 3)) * E])
    expected = act.apply(u, p)
    out = np.empty(3)
    got = np.empty_like(u)
    for k, row in enumerate(u):
        act.apply_kernel(np.ascontiguousarray(row), table, 1, 1, out)
        got[k] = out
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-12)


def test_custom_horizon():
    p = ActuatorParams(u_max=(10.0, 10.0, 10.0), model="deadzone", horizon=(40.0, 20.0, 10.0))
    np.testing.assert_allclose(p.mu, 2 * 10.0 / np.array([40.0, 20.0, 10.0]) ** 2)
    np.testing.assert_allclose(p.alpha, [0.5, 1.0, 2.0])
    np.testing.assert_allclose(act.apply(np.array([100.0, 100.0, 100.0]), p), [10.0, 10.0, 10.0])
    # Default horizon is 2 u_max, also when u_max is changed.
    assert ActuatorParams(u_max=(1.0, 2.0, 3.0)).horizon == (2.0, 4.0, 6.0)


def test_to_dict_round_trip():
    p = ActuatorParams(u_max=(10.0, 20.0, 30.0), model="deadzone", horizon=(30.0, 50.0, 70.0))
    d = p.to_dict()
    assert ActuatorParams(**{k: tuple(v) if k != "model" else v for k, v in d.items()}) == p


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"u_max": (-100.0, 50.0, 25.0)}, "u_max"),
        ({"u_max": (100.0, 0.0, 25.0)}, "u_max"),
        ({"u_max": (100.0, float("nan"), 25.0)}, "u_max"),
        ({"u_max": (100.0, 50.0)}, "u_max"),
        ({"model": "magic"}, "model"),
        ({"model": "deadzone", "horizon": (200.0, -1.0, 50.0)}, "horizon"),
        ({"model": "deadzone", "horizon": (200.0, 100.0)}, "horizon"),
    ],
)
def test_invalid_params_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        ActuatorParams(**kwargs)


def test_unknown_model_message_lists_allowed():
    with pytest.raises(ValueError) as info:
        ActuatorParams(model="linear")
    for name in act.MODELS:
        assert name in str(info.value)


def test_packed_layout_names():
    p = ActuatorParams(u_max=(1.0, 2.0, 3.0), model="deadzone", horizon=(4.0, 5.0, 6.0))
    row = p.to_array()
    np.testing.assert_array_equal(row[act.ACT_UMAX : act.ACT_UMAX + 3], p.u_max)
    np.testing.assert_array_equal(row[act.ACT_HORIZON : act.ACT_HORIZON + 3], p.horizon)
    np.testing.assert_array_equal(row[act.ACT_ALPHA : act.ACT_ALPHA + 3], p.alpha)
    assert row[act.ACT_MODEL] == act.MODELS["deadzone"] == act.AM_DEADZONE
    assert act.MODELS["saturation"] == act.AM_SATURATION


# ------------------------------------------------------------------- in the closed loop

# Limits and horizons for which the dead-zone formula mu E a - mu a^2 / 2 at a = E lands one
# rounding step above u_max in the kernel (the kernel's copy before it used apply_kernel did).
UM_ODD = (0.3, 0.7, 7.0)
E_ODD = (150.0, 3.0, 70.0)


def _deadzone_sim(u_max=(100.0, 50.0, 25.0), horizon=None, **kw):
    from auv_formation_env import scenario as scn
    from auv_formation_env.core import Simulation

    sc = scn.paper()
    acts = tuple(ActuatorParams(u_max=u_max, model="deadzone", horizon=horizon) for _ in range(4))
    return Simulation(sc.replace(actuators=acts), **kw)


@pytest.mark.parametrize("u_max, horizon", [((100.0, 50.0, 25.0), None), (UM_ODD, E_ODD)])
def test_live_actuator_path_is_the_tested_model_and_never_exceeds_u_max(u_max, horizon):
    """Direct commands through the simulation: the applied input is the dead-zone model of the
    command (numpy twin) and never beyond u_max, also at and beyond E."""
    p = ActuatorParams(u_max=u_max, model="deadzone", horizon=horizon)
    sim = _deadzone_sim(u_max, horizon, mode="direct", batch=2)
    e = np.asarray(p.horizon)
    rng = np.random.default_rng(5)
    commands = [e, -e, 3 * e, e * (1 - 1e-15), 0.5 * e, -1e9 * np.ones(3)]
    commands += [rng.uniform(-2, 2, 3) * e for _ in range(30)]
    for u in commands:
        a = np.broadcast_to(u, (2, 4, 3)).copy()
        a[1] = -a[1]
        sim.reset()
        sim.advance(1, action=a)
        np.testing.assert_array_equal(sim.o_cmd, a)
        assert np.all(np.abs(sim.o_app) <= np.asarray(p.u_max))
        np.testing.assert_allclose(sim.o_app, act.apply(a, p), rtol=1e-14, atol=1e-12)
        beyond = np.abs(a) >= e
        np.testing.assert_array_equal(
            np.abs(sim.o_app)[beyond], np.broadcast_to(p.u_max, a.shape)[beyond]
        )


def test_closed_loop_with_the_deadzone_actuators():
    """PPC + RSIOP on the paper scenario with the dead-zone plant (alpha = mu E = 1): every
    recorded applied input is the dead-zone model of its command, within u_max, and the
    formation converges as with saturation."""
    p = ActuatorParams(model="deadzone")
    sim = _deadzone_sim()
    rec = sim.run(n_steps=3000)
    assert np.all(np.isfinite(rec.state))
    np.testing.assert_allclose(rec.applied, act.apply(rec.command, p), rtol=1e-13, atol=1e-12)
    assert np.all(np.abs(rec.applied) <= U_MAX)
    assert np.any(np.abs(rec.command) > 0.5 * E)  # the curved part of the model is used
    assert np.abs(rec.error[0, -1]).max() < 0.5  # m
