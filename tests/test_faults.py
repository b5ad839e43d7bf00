"""Fault injection: each kind acts as documented, files load, errors name the problem."""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env import scenario as scn
from auv_formation_env.core import Simulation
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.fault_report import recovery_time
from auv_formation_env.faults import Fault
from auv_formation_env.layout import LK_LOST, LK_SENT

PAPER = scn.paper()


def run_with(*faults, n=2000, every=10, **kw):
    sim = Simulation(PAPER.replace(faults=tuple(faults)), **kw)
    return sim, sim.run(n_steps=n, record_every=every)


def test_link_outage_stops_deliveries_and_the_age_grows():
    sim, rec = run_with(Fault("link_outage", 5.0, 4.0, link=(2, 1)))
    age = rec.age[0, :, 0]
    t = rec.t
    during = (t >= 5.0 + 1.8) & (t < 9.0)
    assert np.all(np.diff(age[during]) > 0)  # nothing new arrives
    assert age[np.searchsorted(t, 8.9)] == pytest.approx(8.9 - 5.0, abs=0.03)  # last sent at 5 s
    assert age[-1] < 2.1  # back to the delay after the outage
    assert sim.lacc[0, 0, LK_LOST] == pytest.approx(400, abs=1)  # 4 s of packets lost
    assert sim.lacc[0, 1, LK_LOST] == 0  # the other links are untouched


def test_delay_spike_adds_to_the_age():
    _, rec = run_with(Fault("delay_spike", 5.0, 5.0, link=(4, 2), value=2.0))
    age = rec.age[0, :, 2]
    t = rec.t
    k = np.searchsorted(t, 9.5)
    assert age[k] > 3.5  # 1.5-1.75 s of delay plus the 2 s spike


def test_burst_loss_loses_the_given_fraction():
    sim, _ = run_with(Fault("burst_loss", 0.0, 20.0, link=(3, 1), value=0.5))
    lost, sent = sim.lacc[0, 1, LK_LOST], sim.lacc[0, 1, LK_SENT]
    assert abs(lost / sent - 0.5) < 0.05


@pytest.mark.parametrize(
    "fault, check",
    [
        (Fault("actuator_stuck", 5.0, 5.0, auv=3, channel="T5", value=7.0), lambda a: a == 7.0),
        (
            Fault("actuator_limit", 5.0, 5.0, auv=3, channel="T5", value=2.0),
            lambda a: abs(a) <= 2.0,
        ),
    ],
)
def test_actuator_faults_shape_the_applied_input(fault, check):
    _, rec = run_with(fault, every=1, n=1200)
    t = rec.t
    during = (t >= 5.0) & (t < 10.0)
    assert np.all(check(rec.applied[0, during, 2, 2]))
    assert not np.all(check(rec.applied[0, t < 5.0, 2, 2]))


def test_actuator_gain_scales_the_output():
    base = Simulation(PAPER)
    rec0 = base.run(n_steps=501, record_every=1)
    _, rec = run_with(
        Fault("actuator_gain", 5.0, 1.0, auv=2, channel="T1", value=0.5), every=1, n=501
    )
    k = 500  # t = 5.0 s, first faulted step: same state, half the force
    assert rec.applied[0, k, 1, 0] == pytest.approx(0.5 * rec0.applied[0, k, 1, 0])


def test_auv_lost_goes_silent_and_drifts():
    sim, rec = run_with(Fault("auv_lost", 5.0, 10.0, auv=2), every=1, n=1400)
    t = rec.t
    during = (t >= 5.0) & (t < 14.0)
    np.testing.assert_array_equal(rec.applied[0, during, 1], 0.0)
    age = rec.age[0, :, 2]  # AUV4 <- AUV2 goes stale
    assert age[np.searchsorted(t, 13.9)] > 8.0
    assert np.all(np.isfinite(rec.state))


def test_faults_round_trip_through_toml_and_shipped_files_load():
    sc = PAPER.replace(
        faults=(
            Fault("link_outage", 1.0, 2.0, link=(4, 3)),
            Fault("actuator_gain", 3.0, 1.0, auv=1, channel="T4", value=0.4),
        )
    )
    assert scn.loads(sc.to_toml()) == sc
    for name in scn.FAULT_SCENARIOS:
        loaded = scn.builtin(name)
        assert loaded.faults and loaded.name == name


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kind="meteor", start=0, duration=1), "kind"),
        (dict(kind="link_outage", start=-1, duration=1, link=(2, 1)), "start"),
        (dict(kind="link_outage", start=0, duration=0, link=(2, 1)), "duration"),
        (dict(kind="link_outage", start=0, duration=1), "link"),
        (dict(kind="actuator_stuck", start=0, duration=1, auv=1), "channel"),
        (dict(kind="actuator_gain", start=0, duration=1, auv=1, channel="T1", value=2), "value"),
        (dict(kind="burst_loss", start=0, duration=1, link=(2, 1), value=1.5), "probability"),
    ],
)
def test_bad_faults(kw, match):
    with pytest.raises(ValueError, match=match):
        Fault(**kw)


def test_faults_on_missing_links_or_auvs_are_scenario_errors():
    with pytest.raises(scn.ScenarioError, match="not an AUV-to-AUV edge"):
        PAPER.replace(faults=(Fault("link_outage", 0, 1, link=(3, 2)),))
    with pytest.raises(scn.ScenarioError, match="not in 1..4"):
        PAPER.replace(faults=(Fault("auv_lost", 0, 1, auv=7),))
    text = (
        PAPER.to_toml()
        + '\n[[faults]]\nkind = "auv_lost"\nstart = 1.0\nduration = 2.0\nauv = 2\nbogus = 1\n'
    )
    with pytest.raises(scn.ScenarioError, match="bogus"):
        scn.loads(text)


def test_recovery_time_known_numbers():
    t = np.arange(0, 100, 0.1)
    nominal = np.zeros((t.size, 1, 3))
    err = np.zeros_like(nominal)
    err[(t >= 20) & (t < 40), 0, 0] = 1.0  # back to nominal at t = 40
    assert recovery_time(t, err, nominal, end=30.0) == pytest.approx(10.0, abs=1e-9)
    err[t >= 95, 0, 0] = 1.0
    assert recovery_time(t, err, nominal, end=30.0) is None or recovery_time(
        t, err, nominal, end=30.0
    ) == pytest.approx(10.0)


def test_oracle_ignores_link_faults():
    a = Simulation(PAPER, estimator=EstimatorConfig(kind="oracle"))
    b = Simulation(
        PAPER.replace(faults=(Fault("link_outage", 1.0, 5.0, link=(2, 1)),)),
        estimator=EstimatorConfig(kind="oracle"),
    )
    a.advance(1000)
    b.advance(1000)
    np.testing.assert_array_equal(a.state, b.state)


def test_env_info_reports_active_faults():
    import auv_formation_env as afe

    sc = PAPER.replace(faults=(Fault("link_outage", 0.2, 0.3, link=(2, 1)),), horizon=1.0)
    env = afe.parallel_env(scenario=sc)
    env.reset(seed=0)
    seen = []
    while env.agents:
        _, _, _, _, info = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
        seen.append(info["auv_1"]["faults_active"])
    assert seen == [0, 1, 1, 1, 0, 0, 0, 0, 0, 0]  # active on [0.2, 0.5) s, seen at 0.1 s steps


def test_env_takes_faults_as_an_argument():
    import auv_formation_env as afe

    env = afe.parallel_env(
        horizon=1.0,
        faults=[{"kind": "auv_lost", "start": 0.0, "duration": 1.0, "auv": 2}],
    )
    env.reset(seed=0)
    env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    np.testing.assert_array_equal(env.core.sim.o_app[0, 1], 0.0)
    with pytest.raises(ValueError, match="faults"):
        afe.parallel_env(faults=[{"kind": "auv_lost", "begin": 0.0}])


def test_kernel_codes_are_the_kinds_table():
    from auv_formation_env import faults as fl

    codes = {k: getattr(fl, "FK_" + k.upper()) for k in fl.KINDS}
    assert codes == fl.KINDS
    assert all(fl.KINDS[k] < fl.FK_AUV for k in fl.LINK_KINDS)
    assert all(fl.KINDS[k] >= fl.FK_AUV for k in fl.AUV_KINDS)
    assert fl.FK_NONE not in fl.KINDS.values()
    rows = fl.pack_faults([], ((1, 0),), 1, width=2)
    assert np.all(rows[:, fl.F_KIND] == fl.FK_NONE)
