"""RSIOP (eqs. 10-18) and the ablation estimators."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_formation_env import scenario as scn
from auv_formation_env.communication import DelayModel, LinkConfig, LossModel
from auv_formation_env.core import Simulation
from auv_formation_env.dynamics import IX_U, kinematics_matrix
from auv_formation_env.estimators import EstimatorConfig, aic_order, rsiop_forecast

PAPER = scn.paper()
DT = 0.01
DELAY = 2.0


def track(signal, config: EstimatorConfig, horizon: float = 60.0):
    """Forecast ``signal`` behind a 2 s delay with adaptation at every step; errors (K,)."""
    beta = config.prior_coefficients()
    qb = np.zeros_like(beta)
    times = np.arange(-10.0, horizon + DT / 2, DT)
    values = signal(times)
    errs, lag = [], []
    n_hist = int(round(3.0 / DT))
    for k in range(int(round((10.0 + DELAY) / DT)), times.size):
        newest = k - int(round(DELAY / DT))
        sl = slice(max(0, newest - n_hist), newest + 1)
        f = rsiop_forecast(times[sl], values[sl], times[k], beta, qb, config, dt_adapt=DT)
        errs.append(f - values[k])
        lag.append(values[newest] - values[k])
    return np.abs(errs), np.abs(lag), beta


def test_velocity_prior_forecasts_a_ramp_exactly():
    cfg = EstimatorConfig(model="components", prior="velocity")
    err, lag, _ = track(lambda t: 0.7 * t + 3.0, cfg, horizon=5.0)
    assert lag[-1] == pytest.approx(1.4)
    assert err.max() < 1e-9


def test_adaptation_learns_a_ramp_from_the_hold_prior():
    # hold prior: the forecast starts as the delayed sample; the gradient law (12)-(13) pulls the
    # coefficients to sum 1 with a time constant of ~1 / (c1/2 - sqrt(c1^2/4 - c2)) = 6.5 s
    cfg = EstimatorConfig(model="components", prior="hold", delta=1e-12)
    err, lag, beta = track(lambda t: 0.7 * t, cfg, horizon=60.0)
    assert err[0] == pytest.approx(lag[0], rel=1e-3)
    assert err[-1] < 0.02 * lag[-1]
    assert beta.sum() == pytest.approx(1.0, abs=0.02)


def test_sinusoid_behind_a_two_second_delay():
    # A sin(w t) with a 20 s period: the delayed sample is off by up to 2 A sin(w tau / 2)
    # = 0.62 A. On increments the AR(2) model of a sinusoid is exact, beta = [2 cos(w sigma), -1];
    # once adapted, what is left is the interpolation of the sigma grid: measured 0.0015 A.
    w = 2 * math.pi / 20.0
    cfg = EstimatorConfig(model="components", prior="acceleration")
    err, lag, beta = track(lambda t: np.sin(w * t), cfg, horizon=60.0)
    late = slice(len(err) // 2, None)
    assert lag[late].max() == pytest.approx(2 * math.sin(w * DELAY / 2), rel=0.01)
    assert err[late].max() < 0.01
    assert err[late].max() < 0.02 * lag[late].max()
    sigma = DELAY / cfg.steps
    np.testing.assert_allclose(beta, [2 * math.cos(w * sigma), -1.0], atol=5e-3)


def test_forecast_guard_bounds_an_explosive_fit():
    cfg = EstimatorConfig(model="components", prior="velocity", order=1, guard=2.0)
    times = np.arange(0.0, 1.0, DT)
    values = 0.1 * times
    beta = np.array([3.9])  # |root| > 1: would grow 3.9^10 over ten forecast steps
    f = rsiop_forecast(times, values, times[-1] + DELAY, beta, np.zeros(1), cfg)
    d_max = 0.1 * DELAY / cfg.steps  # largest measured increment on the sigma grid
    assert abs(f - values[-1]) <= cfg.steps * (cfg.guard * d_max + cfg.floor) + 1e-12


@pytest.mark.parametrize("order", [1, 2, 3, 5])
def test_forecast_recursion_matches_an_independent_eq18(order):
    """n recursive one-step forecasts on increments, each clamped by the guard, against a plain
    Python eq. (18) (order 2 has its own compiled path)."""
    rng = np.random.default_rng(order)
    cfg = EstimatorConfig(model="components", order=order, steps=7, guard=1.5)
    times = np.arange(0.0, 3.0, 0.1)
    for _ in range(5):
        values = np.cumsum(rng.normal(size=times.size))
        beta = rng.uniform(-1.2, 1.2, order)
        t_now = times[-1] + rng.uniform(0.3, 2.5)
        got = rsiop_forecast(times, values, t_now, beta.copy(), np.zeros(order), cfg)
        sigma = (t_now - times[-1]) / cfg.steps
        g = np.interp(times[-1] - sigma * np.arange(order + 2), times, values)
        inc = list(g[:-1] - g[1:])  # D_1 .. D_{p+1}, newest first
        lim = cfg.guard * max(abs(v) for v in inc) + cfg.floor
        h, want = inc[:order], g[0]
        for _ in range(cfg.steps):
            d = min(max(sum(b * x for b, x in zip(beta, h, strict=True)), -lim), lim)
            h = [d] + h[:-1]
            want += d
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_coefficients_leaving_the_box_reset_to_the_prior():
    cfg = EstimatorConfig(model="components", prior="acceleration", beta_max=4.0)
    times = np.arange(0.0, 1.0, DT)
    values = np.sin(times)
    beta = np.array([4.5, -1.0])
    qb = np.zeros(2)
    rsiop_forecast(times, values, times[-1] + 1.0, beta, qb, cfg, dt_adapt=DT)
    np.testing.assert_array_equal(beta, [2.0, -1.0])
    np.testing.assert_array_equal(qb, [0.0, 0.0])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kind="kalman"), "kind"),
        (dict(order=0), "order"),
        (dict(order=9), "order"),
        (dict(steps=0), "steps"),
        (dict(c2=-1.0), "c2"),
        (dict(prior="zero"), "prior"),
        (dict(prior="acceleration", order=1), "order >= 2"),
        (dict(model="neural"), "model"),
        (dict(order_selection="bic"), "order_selection"),
        (dict(order_selection="aic", order=4, aic_window=7), "aic_window"),
        (dict(aic_every=0.0), "aic_every"),
    ],
)
def test_bad_estimator_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        EstimatorConfig(**kw)


def _pred_errors(estimator: str, sc=PAPER, n=6000):
    sim = Simulation(sc, estimator=EstimatorConfig(kind=estimator))
    rec = sim.run(n_steps=n, record_every=10)
    pos = np.linalg.norm(rec.pred_error[0, :, :, :3], axis=-1)
    vel = np.linalg.norm(rec.pred_error[0, :, :, 5:8], axis=-1)
    return rec.t, pos, vel


def test_rsiop_on_recorded_auv_trajectories_beats_delayed_by_far():
    t, pos_r, vel_r = _pred_errors("rsiop")
    _, pos_d, _ = _pred_errors("delayed")
    late = t >= 20.0
    # measured: <= 0.007 m after 20 s on the paper scenario; the AUVs move at ~1 m/s, so the
    # delayed samples (1.25-2.25 s old) are off by metres
    assert pos_r[late].max() < 0.05
    assert vel_r[late].max() < 0.05
    assert pos_r[late].max() < 0.05 * pos_d[late].max()
    assert pos_d[late].max() > 0.5


def test_oracle_has_no_prediction_error_and_dead_reckoning_is_between():
    t, pos_o, _ = _pred_errors("oracle", n=3000)
    assert pos_o.max() == 0.0
    _, pos_dr, _ = _pred_errors("dead-reckoning", n=3000)
    _, pos_d, _ = _pred_errors("delayed", n=3000)
    late = t >= 20.0
    assert pos_dr[late].mean() < 0.2 * pos_d[late].mean()


def test_rsiop_copes_with_lossy_irregular_arrivals():
    link = LinkConfig(DelayModel.constant(1.5), loss=LossModel(model="bernoulli", p=0.3))
    links = tuple(None if j == 0 else link for _, j in PAPER.graph.edges)
    t, pos, vel = _pred_errors("rsiop", PAPER.replace(links=links))
    late = t >= 20.0
    assert np.all(np.isfinite(pos))
    assert pos[late].max() < 0.1


# ------------------------------------------------------------------ Akaike order selection


def _ar_series(coef, n, rng):
    """Increments of a stable AR(len(coef)) process, newest first."""
    p = len(coef)
    x = np.zeros(n + 200)
    for t in range(p, x.size):
        x[t] = np.dot(coef, x[t - p : t][::-1]) + rng.standard_normal()
    return x[200:][::-1].copy()


def _aic_numpy(d, p_max, m):
    """Independent reference: lstsq fits and the same criterion."""
    crit = []
    y = d[:m]
    for p in range(1, p_max + 1):
        x = np.stack([d[1 + a : 1 + a + m] for a in range(p)], axis=1)
        beta, *_ = np.linalg.lstsq(x, y, rcond=None)
        rss = float(np.sum((y - x @ beta) ** 2))
        crit.append(m * math.log(rss / m) + 2 * p)
    return int(np.argmin(crit)) + 1, crit


def test_aic_order_matches_an_independent_least_squares_reference():
    rng = np.random.default_rng(3)
    for trial in range(30):
        p_true = 1 + trial % 4
        coef = rng.uniform(-0.5, 0.5, p_true) / p_true
        coef[-1] = 0.6 * np.sign(coef[-1] or 1.0) / p_true  # a clearly non-zero last lag
        d = _ar_series(coef, 300, rng)
        want, crit = _aic_numpy(d, 6, 200)
        srt = np.sort(crit)
        if srt[1] - srt[0] < 1e-6:  # a numerical tie: either answer is right
            continue
        assert aic_order(d, 6, 200) == want


def test_aic_finds_the_order_of_a_known_ar_process():
    rng = np.random.default_rng(0)
    coef = np.array([0.5, -0.3, 0.4])
    picks = [aic_order(_ar_series(coef, 500, rng), 8, 400) for _ in range(20)]
    assert min(picks) >= 3  # never under-fits a strong AR(3)
    assert np.mean(np.array(picks) == 3) >= 0.6  # and mostly picks it exactly


def test_aic_of_a_held_signal_is_order_one():
    assert aic_order(np.zeros(60), 8, 40) == 1
    assert aic_order(np.full(60, 0.25), 4, 40) == 1  # a ramp: D_1 = D_2 explains it all
    # constant acceleration: D_1 = 2 D_2 - D_3 exactly, so order 2 and no more
    assert aic_order(0.01 * np.arange(60.0)[::-1], 8, 40) == 2


def test_aic_with_order_one_is_the_fixed_order_one_predictor():
    short = PAPER.replace(horizon=20.0)
    a = Simulation(short, estimator=EstimatorConfig(order=1))
    b = Simulation(short, estimator=EstimatorConfig(order=1, order_selection="aic"))
    ra, rb = a.run(), b.run()
    np.testing.assert_array_equal(ra.state, rb.state)


def test_aic_selection_in_the_closed_loop():
    short = PAPER.replace(horizon=30.0)
    cfg = EstimatorConfig(order=6, order_selection="aic", aic_every=0.5)
    sim = Simulation(short, estimator=cfg)
    rec = sim.run()
    assert np.all(np.isfinite(rec.state))
    sel = sim.p_sel[0, :, 5:]  # the kinematic model fits the 5 velocities
    assert sel.min() >= 1 and sel.max() <= 6
    assert len(np.unique(sel)) > 1  # the components do not all need the same order
    # coefficients beyond each component's order are zero
    for lk in range(sim.n_links):
        for c in range(5, 10):
            assert np.all(sim.beta[0, lk, c, sim.p_sel[0, lk, c] :] == 0.0)
    # deterministic
    again = Simulation(short, estimator=cfg)
    np.testing.assert_array_equal(again.run().state, rec.state)


def test_rsiop_forecast_updates_non_contiguous_coefficients_in_place():
    cfg = EstimatorConfig(order=2, model="components")
    t = np.arange(0.0, 3.0, 0.1)
    v = 0.5 * t
    b, q = np.zeros(4)[::2], np.zeros(4)[::2]  # strided views
    b2, q2 = np.zeros(2), np.zeros(2)
    f1 = rsiop_forecast(t, v, 4.0, b, q, cfg, dt_adapt=0.01)
    f2 = rsiop_forecast(t, v, 4.0, b2, q2, cfg, dt_adapt=0.01)
    assert f1 == f2
    assert np.any(b2 != 0.0)
    np.testing.assert_array_equal(b, b2)
    np.testing.assert_array_equal(q, q2)


@pytest.mark.parametrize("steps", [1, 2, 10])
def test_kinematic_forecast_carries_the_pose_by_the_midpoint_rule(steps):
    """With the hold prior and (almost) no adaptation the forecast velocities are the newest
    received ones, so each link's estimated pose is the midpoint rule of eta_dot = J(eta) nu
    over n grid steps of sigma = age / n from the newest received pose (here with the numpy
    kinematics_matrix and libm trig). The formations turn behind 1.75-2.25 s delays, so with
    n = 1 some half-step angles exceed the kernel's Taylor range (0.1 rad) and its libm branch
    is exercised too."""
    sc = scn.builtin("paper").replace(horizon=20.0)
    cfg = EstimatorConfig(steps=steps, prior="hold", c2=1e-12, smooth=False)
    sim = Simulation([sc, sc.replace(seed=1), sc], estimator=cfg, mode="direct")
    sim.reset()
    act = np.zeros((3, sc.n_auv, 3))
    act[..., 0] = 60.0
    act[..., 1] = [[10.0], [-10.0], [0.0]]  # pitch torque: climb, dive, level
    act[..., 2] = [[25.0], [-25.0], [15.0]]  # yaw torque
    sim.advance(900, action=act)
    assert sim.status.max() < 0
    big = 0
    for b in range(3):
        t = float(sim.times[b])
        for lk in range(sim.n_links):
            nw = sim.r_newest[b, lk]
            sigma = (t - sim.r_send[b, lk, nw]) / steps
            eta, nu = sim.r_state[b, lk, nw, :5], sim.r_state[b, lk, nw, 5:]
            for _ in range(steps):
                # midpoint pose: pitch half a step on, then yaw half a step at that pitch
                dth = 0.5 * sigma * nu[3]
                dps = 0.5 * sigma * nu[4] / math.cos(eta[3] + dth)
                big += max(abs(dth), abs(dps)) > 0.1
                mid = np.concatenate([eta[:3], [eta[3] + dth, eta[4] + dps]])
                eta = eta + sigma * kinematics_matrix(mid) @ nu
            np.testing.assert_allclose(sim.o_est[b, lk, :5], eta, atol=1e-10)
            np.testing.assert_allclose(sim.o_est[b, lk, 5:], nu, atol=1e-9)
    if steps == 1:
        assert big > 0  # the libm path was taken
    elif steps == 10:
        assert big == 0


# ------------------------------------------------------------------ kernel phases and twins


@pytest.mark.long
def test_kernel_resampling_equals_numpy_interp_on_a_ring_buffer():
    """`grid_weights` + `resample` (the kernel's) against np.interp (the one in
    `rsiop_forecast`): irregular spacing, a wrapped ring buffer, targets before the oldest."""
    import numba as nb

    from auv_formation_env.estimators import grid_weights, resample

    @nb.njit
    def at_grid(r_send, r_state, newest, n_valid, s_new, sigma, m):
        gi = np.empty(m, dtype=np.int64)
        gf = np.empty(m)
        out = np.empty((10, m))
        grid_weights(r_send, 0, 0, newest, n_valid, r_send.shape[2], s_new, sigma, gi, gf)
        resample(r_state, 0, 0, 0, gi, gf, out)
        return out

    rng = np.random.default_rng(3)
    rsize = 24
    for trial in range(40):
        n_valid = int(rng.integers(2, rsize + 1))
        times = np.cumsum(rng.uniform(0.005, 0.05, n_valid) * (1 + 5 * (rng.random(n_valid) < 0.1)))
        values = rng.normal(size=(n_valid, 10)).cumsum(axis=0)
        newest = int(rng.integers(0, rsize))
        # the slots outside the valid range hold stale samples (the kernel's ring is always full)
        r_send = np.full((1, 1, rsize), -1e3)
        r_state = np.full((1, 1, rsize, 10), 1e6)
        slots = (newest - np.arange(n_valid - 1, -1, -1)) % rsize  # oldest .. newest
        r_send[0, 0, slots] = times
        r_state[0, 0, slots] = values
        m = int(rng.integers(1, 30))
        sigma = (times[-1] - times[0]) * rng.uniform(0.01, 0.2) * (1 + (trial % 4 == 0))
        got = at_grid(r_send, r_state, newest, n_valid, times[-1], sigma, m)
        targets = times[-1] - sigma * np.arange(m)
        for c in range(10):
            want = np.interp(targets, times, values[:, c])
            np.testing.assert_allclose(got[c], want, rtol=1e-12, atol=1e-12)


def test_dead_reckoning_is_eta_plus_j_nu_age_of_the_newest_sample():
    """The kernel's dead reckoning against the numpy kinematics (dynamics.kinematics_matrix)."""
    link = LinkConfig(DelayModel.constant(1.3), period=0.2, loss=LossModel("bernoulli", p=0.3))
    sc = PAPER.replace(links=tuple(None if j == 0 else link for _, j in PAPER.graph.edges))
    sim = Simulation(sc, estimator=EstimatorConfig(kind="dead-reckoning"), batch=2)
    for _ in range(6):
        sim.advance(157)
        age = sim.o_age[..., None]
        eta, nu = sim.newest_state[..., :IX_U], sim.newest_state[..., IX_U:]
        want = eta + age * np.einsum("...ij,...j->...i", kinematics_matrix(eta), nu)
        assert np.all(sim.o_age > 0.0)
        np.testing.assert_allclose(sim.o_est[..., :IX_U], want, rtol=1e-13, atol=1e-12)
        np.testing.assert_array_equal(sim.o_est[..., IX_U:], nu)


def test_kernel_codes_are_the_tables():
    from auv_formation_env import estimators as es

    assert (es.EK_ORACLE, es.EK_DELAYED, es.EK_DEAD_RECKONING, es.EK_RSIOP) == tuple(
        es.KINDS[k] for k in ("oracle", "delayed", "dead-reckoning", "rsiop")
    )
    assert (es.EM_COMPONENTS, es.EM_KINEMATIC) == (es.MODELS["components"], es.MODELS["kinematic"])
    assert (es.OS_FIXED, es.OS_AIC) == (es.ORDER_SELECTIONS["fixed"], es.ORDER_SELECTIONS["aic"])
    assert (es.PR_VELOCITY, es.PR_ACCELERATION) == (
        es.PRIORS["velocity"],
        es.PRIORS["acceleration"],
    )
