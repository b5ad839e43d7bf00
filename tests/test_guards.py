"""The guards of the ppc-guarded reference (controllers.Guards): pitch envelope, funnel
recovery, anti-windup widening, the new funnel metrics, and no divergence on hard tiers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_formation_env.controllers import (
    ControllerConfig,
    Guards,
    antiwindup_step,
    funnel_recovery,
    pitch_envelope,
    pitch_protection,
)
from auv_formation_env.core import Simulation
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.runner import run, summarize
from auv_formation_env.scenario import paper

ORACLE = EstimatorConfig(kind="oracle")


def _shifted(axis: int, d: float, auv: int = 1):
    sc = paper()
    eta = [list(r) for r in sc.eta0]
    eta[auv][axis] += d
    return sc.replace(eta0=tuple(map(tuple, eta)))


# ------------------------------------------------------------------------------ units


def test_pitch_envelope_bounds():
    th_max, k = math.radians(45), 0.5
    # inside the envelope a moderate demand passes unchanged
    assert pitch_envelope(0.05, 0.0, th_max, k) == 0.05
    # near the upper edge the demand is capped at k (theta_max - theta)
    th = math.radians(40)
    assert pitch_envelope(1.0, th, th_max, k) == pytest.approx(k * (th_max - th))
    assert pitch_envelope(-1.0, -th, th_max, k) == pytest.approx(-k * (th_max - th))
    # beyond the edge it drives back
    assert pitch_envelope(1.0, math.radians(50), th_max, k) < 0.0


def test_pitch_protection_is_a_clip_between_the_envelope_moments():
    rng = np.random.default_rng(0)
    th_max, k, k2q, mq, aq = math.radians(45), 0.5, 200.0, 30.0, 1.0
    for _ in range(200):
        th, q, h, u = (
            rng.uniform(-1.4, 1.4),
            rng.uniform(-1, 1),
            rng.normal(0, 50),
            rng.normal(0, 500),
        )
        out = pitch_protection(u, th, q, th_max, k, k2q, mq, h, aq)
        q_hi, q_lo = k * (th_max - th), -k * (th_max + th)
        u_hi = (mq * (-k * q) - k2q * (q - q_hi) + h) / aq
        u_lo = (mq * (-k * q) - k2q * (q - q_lo) + h) / aq
        assert u_lo < u_hi
        assert out == pytest.approx(min(max(u, u_lo), u_hi))


def test_funnel_recovery_rule():
    # inside: untouched
    assert funnel_recovery(1.0, 5.0, 2.0, 0.1, 2.0) == (False, 5.0, 2.0)
    # past (1 - margin) of the upper bound: the upper side becomes width |e|, the lower stays
    hit, up, lo = funnel_recovery(4.6, 5.0, 2.0, 0.1, 2.0)
    assert hit and up == pytest.approx(9.2) and lo == 2.0
    hit, up, lo = funnel_recovery(-1.9, 5.0, 2.0, 0.1, 2.0)
    assert hit and up == 5.0 and lo == pytest.approx(3.8)


def test_antiwindup_step_exact_and_one_sided():
    gain, decay, dt = 1.0, 0.5, 0.01
    ed = math.exp(-decay * dt)
    lam, t = 0.0, 0.0
    for _ in range(300):  # saturated by 0.4 for 3 s: the exact solution of lam_dot = ...
        lam = antiwindup_step(lam, 0.4, gain, decay, ed)
        t += dt
    assert lam == pytest.approx(gain * 0.4 / decay * (1 - math.exp(-decay * t)), rel=1e-12)
    grown = lam
    for _ in range(100):  # nothing saturates: only decay
        new = antiwindup_step(lam, 0.0, gain, decay, ed)
        assert new < lam
        lam = new
    assert lam == pytest.approx(grown * math.exp(-decay * 1.0), rel=1e-12)


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"theta_max": 2.0}, "theta_max"),
        ({"pitch_gain": 0.0}, "pitch_gain"),
        ({"recovery_margin": 0.6}, "recovery_margin"),
        ({"recovery_width": 1.05}, "recovery_width"),
        ({"antiwindup": 1}, "antiwindup"),
    ],
)
def test_guards_refuse_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        Guards(**kw)


def test_guards_only_for_ppc():
    with pytest.raises(ValueError, match="kind='ppc'"):
        ControllerConfig(kind="backstepping", guards=Guards())


# ------------------------------------------------------------------------------ closed loop


def test_pitch_envelope_holds_in_a_closed_loop_that_drives_it_hard():
    """A 25 m depth error: the paper's law pitches the AUV to 90 deg; with a 20 deg envelope
    the pitch stays within it (up to 1 deg of inner-loop lag)."""
    sc = _shifted(2, 25.0)
    th_max = math.radians(20.0)
    g = Guards(theta_max=th_max, recovery=False, antiwindup=False)
    guarded = run(sc, ControllerConfig.guarded(guards=g), ORACLE, horizon=60.0, record_every=10)
    assert np.abs(guarded.records.state[..., 3]).max() <= th_max + math.radians(1.0)
    plain = run(sc, ControllerConfig(), ORACLE, horizon=60.0, record_every=10)
    assert np.abs(plain.records.state[..., 3]).max() > th_max + math.radians(20.0)


def test_funnel_recovery_unpins_w1():
    """An initial error twice the funnel: the paper's law clamps it and W1 pins at its largest
    value; with recovery the funnel is re-initialised, W1 stays moderate, and the error
    converges back inside the prescribed funnel."""
    sc = _shifted(0, 8.0)
    g = Guards(theta_max=None, antiwindup=False)
    guarded = run(sc, ControllerConfig.guarded(guards=g), ORACLE, horizon=40.0, record_every=10)
    plain = run(sc, ControllerConfig(), ORACLE, horizon=40.0, record_every=10)
    assert guarded.metrics["funnel_recoveries"] >= 1
    assert plain.metrics["funnel_recoveries"] == 0
    w1_g = np.abs(guarded.records.w1[0, :, 1, 0])
    w1_p = np.abs(plain.records.w1[0, :, 1, 0])
    # the clamp's W1: e = (1 - clamp) U on the funnel (U, L) of t = 0
    u0, l0, c = 5.1, 1.1, ControllerConfig().clamp
    e = (1 - c) * u0
    w1_clamp = u0 * l0 * e / ((u0 - e) * (l0 + e))
    assert w1_p.max() == pytest.approx(w1_clamp, rel=1e-6)
    assert w1_g.max() < 0.2 * w1_clamp
    seen, up = guarded.records.seen[0, -1, 1, 0], guarded.records.upper[0, -1, 1, 0]
    assert abs(seen) < up


def test_antiwindup_grows_while_saturated_and_decays_otherwise():
    sc = paper()
    g = Guards(theta_max=None, recovery=False)
    sim = Simulation(sc, controller=ControllerConfig.guarded(guards=g), estimator=ORACLE)
    lam, sat = [], []
    for _ in range(1500):
        before = sim.aw[0].copy()
        sim.advance(1)
        lam.append((before, sim.aw[0].copy()))
        sat.append(np.any(np.abs(sim.o_cmd[0]) > sim.act[0, :, :3] + 1e-12, axis=1))
    grew = decayed = 0
    for (b, a), s in zip(lam, sat, strict=True):
        for i in range(sc.n_auv):
            if s[i]:
                assert a[i] >= b[i] * math.exp(-g.antiwindup_decay * sc.dt) - 1e-15
                grew += a[i] > b[i]
            else:
                assert a[i] <= b[i]
                decayed += a[i] < b[i]
    assert grew > 0 and decayed > 0  # the paper's start saturates, then it settles


def test_funnel_metrics():
    r = run(paper(), ControllerConfig(), ORACLE, horizon=80.0, record_every=100)
    m = r.metrics
    assert m["funnel_exit_steps_total"] == 0
    assert m["inside_funnel_fraction"] == 1.0 and m["inside_funnel_fraction_steady"] == 1.0
    assert m["success"] and not m["diverged"]
    r = run(_shifted(0, 8.0), ControllerConfig(), ORACLE, horizon=80.0, record_every=100)
    m = r.metrics
    # the AUV starts outside the 5.1 m funnel: exits counted per axis, inside per AUV-step
    n_out = m["funnel_exit_steps"]["x"]
    assert n_out > 0
    steps = int(round(80.0 / paper().dt))
    assert m["inside_funnel_fraction"] <= 1.0 - n_out / (steps * 4) + 1e-12
    assert m["inside_funnel_fraction"] >= 1.0 - m["funnel_exit_steps_total"] / (steps * 4) - 1e-12


@pytest.mark.long
def test_guarded_does_not_diverge_on_hard_tiers():
    """Fixed test seeds of long_delays, n8 and combined over 60 s (the paper's controller
    pitches over in several of them)."""
    from auv_formation_env.env_core import FormationCore

    pytest.importorskip("baselines")
    from baselines.benchmark import TIERS
    from baselines.config import TEST_SEED_BASE

    for name in ("long_delays", "n8", "combined"):
        tier = TIERS[name]
        core = FormationCore(
            scenario=tier.scenario(),
            num_envs=6,
            action_mode="reference",
            controller=ControllerConfig.guarded(),
            estimator=EstimatorConfig(kind="rsiop"),
            randomize=tier.randomize,
            horizon=60.0,
        )
        core.reset(seeds=[TEST_SEED_BASE + k for k in range(6)])
        core.sim.advance(int(round(60.0 / core.sim.dt)))
        assert np.all(core.sim.status < 0), name
        assert all(summarize(core.sim, b)["diverged"] is False for b in range(6))
