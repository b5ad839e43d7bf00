"""The kernel's metric accumulators (metrics.accumulate*) against numpy on the records."""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env import layout, runner
from auv_formation_env import metrics as mt
from auv_formation_env import scenario as scn
from auv_formation_env.communication import DelayModel, LinkConfig, LossModel
from auv_formation_env.core import Simulation
from auv_formation_env.dynamics import IX_U, IX_W, IX_X, IX_Z
from auv_formation_env.metrics import MetricsConfig
from auv_formation_env.runner import summarize


def test_accumulators_equal_numpy_on_the_records():
    sc = scn.paper()
    link = LinkConfig(DelayModel.constant(1.0), loss=LossModel("bernoulli", p=0.2))
    sc = sc.replace(links=tuple(None if j == 0 else link for _, j in sc.graph.edges))
    cfg = MetricsConfig(settle_band=0.5, steady_from=20.0, pred_band_pos=0.2, pred_band_vel=0.1)
    n = 3000
    sim = Simulation(sc, metrics=cfg)
    rec = sim.run(n_steps=n)
    dt = sim.dt
    e = rec.error[0, :n]  # phase A at t_0 .. t_{n-1}: the intervals [t_k, t_k+1)
    t = rec.t[:n]
    acc, lacc, facc = sim.acc[0], sim.lacc[0], sim.facc[0]
    a = mt
    np.testing.assert_allclose(
        acc[:, a.A_IAE : a.A_IAE + 3], np.abs(e).sum(axis=0) * dt, rtol=1e-12
    )
    np.testing.assert_allclose(
        facc[a.FA_MAXSUM : a.FA_MAXSUM + 3], np.abs(e).sum(axis=1).max(axis=0), rtol=1e-14
    )
    assert facc[a.FA_END] == pytest.approx(n * dt)
    exits = (e >= rec.upper[0, :n]) | (e <= -rec.lower[0, :n])
    np.testing.assert_array_equal(acc[:, a.A_EXIT : a.A_EXIT + 3], exits.sum(axis=0))
    outside = np.abs(e) > cfg.settle_band
    last = np.where(outside, t[:, None, None], -dt).max(axis=0)
    np.testing.assert_array_equal(acc[:, a.A_LASTV : a.A_LASTV + 3], last)
    steady = t >= cfg.steady_from - 1e-9
    np.testing.assert_array_equal(acc[:, a.A_SSMAX : a.A_SSMAX + 3], np.abs(e[steady]).max(axis=0))
    app, cmd = rec.applied[0, :n], rec.command[0, :n]
    u_max = sim.act[0, :, mt.ACT_UMAX : mt.ACT_UMAX + 3]
    np.testing.assert_array_equal(acc[:, a.A_MAXT : a.A_MAXT + 3], np.abs(app).max(axis=0))
    np.testing.assert_array_equal(acc[:, a.A_SAT : a.A_SAT + 3], (np.abs(cmd) > u_max).sum(axis=0))
    tv = np.abs(np.diff(app, axis=0)).sum(axis=0)
    np.testing.assert_allclose(acc[:, a.A_TV : a.A_TV + 3], tv, rtol=1e-12)
    # links: phase A ran at t_0 .. t_n, so every record counts for the age
    np.testing.assert_allclose(lacc[:, a.LK_AGESUM], rec.age[0].sum(axis=0), rtol=1e-12)
    np.testing.assert_array_equal(lacc[:, a.LK_AGEMAX], rec.age[0].max(axis=0))
    pe = rec.pred_error[0]
    for col, band, sl in (
        (a.LK_SETP, cfg.pred_band_pos, slice(IX_X, IX_Z + 1)),  # position
        (a.LK_SETV, cfg.pred_band_vel, slice(IX_U, IX_W + 1)),  # velocity u, v, w
    ):
        out = np.linalg.norm(pe[..., sl], axis=-1) > band
        want = np.where(out, rec.t[:, None], -dt).max(axis=0)
        np.testing.assert_array_equal(lacc[:, col], want)
    m = summarize(sim)
    assert m["links"]["2<-1"]["sent"] == n + 1
    assert m["links"]["2<-1"]["lost"] + m["links"]["2<-1"]["delivered"] <= n + 1
    assert m["steady_state_from"] == cfg.steady_from


def test_metrics_config_packs_by_name():
    cfg = MetricsConfig(settle_band=0.2, steady_from=100.0, pred_band_pos=0.3, pred_band_vel=0.4)
    row = cfg.to_array(horizon=150.0)
    assert row.shape == (layout.N_MPAR,)
    assert row[layout.M_SETTLE_BAND] == 0.2 and row[layout.M_STEADY_FROM] == 75.0
    assert row[layout.M_BAND_POS] == 0.3 and row[layout.M_BAND_VEL] == 0.4


def test_held_metrics_equal_the_plain_ones_without_a_divergence_and_charge_one_otherwise():
    sim = Simulation(scn.paper())
    sim.advance(200)
    m = summarize(sim)
    held = runner.held_metrics(sim, 0, m, sim.o_err[0], 10.0)
    assert held == {"iae_held": m["iae"], "funnel_exit_steps_held": m["funnel_exit_steps_total"]}
    # as if it had frozen at 2 s with a 100 m error on x: charged to the 10 s horizon, outside
    # the funnel at each of the 800 remaining steps of every AUV; a zero error never is
    err = np.zeros((sim.n_auv, 3))
    err[:, 0] = 100.0
    held = runner.held_metrics(sim, 0, {**m, "diverged": True}, err, 10.0)
    assert held["iae_held"]["x"] == pytest.approx(m["iae"]["x"] + 800.0 * sim.n_auv)
    assert held["iae_held"]["y"] == m["iae"]["y"]
    assert held["funnel_exit_steps_held"] == m["funnel_exit_steps_total"] + 800 * sim.n_auv
    held = runner.held_metrics(sim, 0, {**m, "diverged": True}, 0.0 * err, 10.0)
    assert held["funnel_exit_steps_held"] == m["funnel_exit_steps_total"]
