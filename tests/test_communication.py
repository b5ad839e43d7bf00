"""Tests of the configuration side of auv_formation_env.communication (no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env import communication as cm
from auv_formation_env.communication import DelayModel, LinkConfig, LossModel, arrival_time
from auv_formation_env.signals import Harmonic, pack_signals

HSET = settings(max_examples=60, deadline=None, database=None)

W600 = math.pi / 600.0
TAU_A = Harmonic.from_parts(bias=2.0, cos=[(-0.25, W600, 0.0)])  # tau21 = tau31
TAU_B = Harmonic.from_parts(bias=1.5, cos=[(0.25, W600, 0.0)])  # tau42 = tau43


@st.composite
def admissible_delays(draw, max_rate=0.95):
    """Harmonic delays that stay >= 0 and have |tau'| <= max_rate < 1."""
    n = draw(st.integers(1, 3))
    terms = []
    budget = max_rate
    for _ in range(n):
        w = draw(st.floats(0.01, 5.0))
        a = draw(st.floats(-1.0, 1.0)) * budget / w / n
        terms.append((a, w, draw(st.floats(-3.0, 3.0))))
    spread = sum(abs(a) for a, _, _ in terms)
    bias = spread + draw(st.floats(0.0, 3.0))
    return Harmonic(bias=bias, terms=tuple(terms))


# --------------------------------------------------------------------------- DelayModel


def test_constant_delay():
    d = DelayModel.constant(1.25)
    assert d.model == "constant"
    assert d.signal(37.0) == 1.25
    assert d.bound == 1.25


@pytest.mark.parametrize("tau", [-0.1, -5.0, math.nan, math.inf])
def test_negative_or_non_finite_constant_delay_rejected(tau):
    with pytest.raises(ValueError, match="delay must be"):
        DelayModel.constant(tau)


@pytest.mark.parametrize(
    "signal",
    [
        Harmonic(bias=-0.5),
        Harmonic(bias=0.2, terms=((0.25, 0.01, 0.0),)),
        Harmonic(bias=1.0, terms=((0.6, 0.01, 0.0), (-0.6, 0.02, 1.0))),
    ],
)
def test_delays_reaching_below_zero_rejected(signal):
    with pytest.raises(ValueError, match=r"delay must stay >= 0"):
        DelayModel.harmonic(signal)


@pytest.mark.parametrize(
    "terms",
    [
        ((2.0, 0.5, 0.0),),  # |tau'| reaches exactly 1
        ((1.0, 3.0, 0.0),),
        ((0.5, 1.0, 0.0), (0.5, 1.2, 0.3)),
    ],
)
def test_delays_changing_as_fast_as_time_rejected(terms):
    with pytest.raises(ValueError, match=r"\|tau'\| < 1"):
        DelayModel.harmonic(Harmonic(bias=10.0, terms=terms))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"model": "radio"}, "'model'"),
        ({"model": "harmonic", "signal": Harmonic(bias=1.0, slope=0.1)}, "slope"),
        ({"model": "constant", "signal": Harmonic(1.0, 0.0, ((0.1, 0.1, 0.0),))}, "constant"),
        ({"model": "acoustic", "processing": -1.0}, "'processing'"),
        ({"model": "acoustic", "jitter": -0.1}, "'jitter'"),
        ({"model": "acoustic", "sound_speed": 0.0}, "'sound_speed'"),
        ({"max_delay": -1.0}, "'max_delay'"),
        ({"signal": 2.0}, "'signal'"),
    ],
)
def test_invalid_delay_models_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DelayModel(**kwargs)


def test_paper_delays_accepted_and_bounded():
    for sig, top in ((TAU_A, 2.25), (TAU_B, 1.75)):
        d = DelayModel.harmonic(sig)
        assert d.bound == pytest.approx(top)
        t = np.linspace(0.0, 2400.0, 24001)
        values = d.signal(t)
        assert np.all(values <= d.bound + 1e-12)
        assert np.all(values >= 0.0)
        assert np.max(values) == pytest.approx(top, abs=1e-9)  # the bound is tight


@HSET
@given(admissible_delays(), st.floats(0.0, 1e4))
def test_bound_is_above_the_delay_everywhere(sig, t0):
    d = DelayModel.harmonic(sig)
    t = t0 + np.linspace(0.0, 100.0, 2001)
    assert np.all(d.signal(t) <= d.bound + 1e-12)
    assert np.all(d.signal(t) >= -1e-12)


def test_acoustic_bound_and_override():
    d = DelayModel(model="acoustic", sound_speed=1500.0, processing=0.3, jitter=0.2)
    assert d.bound == pytest.approx(0.3 + 0.2 + 1000.0 / 1500.0)
    assert DelayModel(model="acoustic", max_delay=4.0).bound == 4.0
    assert DelayModel.harmonic(TAU_A).bound == 2.25
    assert DelayModel(model="harmonic", signal=TAU_A, max_delay=3.0).bound == 3.0


# --------------------------------------------------------------------------- arrival time


@pytest.mark.parametrize("sig", [TAU_A, TAU_B], ids=["tau21", "tau42"])
def test_arrival_time_solves_paper_delays(sig):
    row = pack_signals([sig])[0]
    for s in np.concatenate([np.linspace(0.0, 2400.0, 4801), [1e4, 12345.678]]):
        a = arrival_time(row, float(s))
        assert abs(a - sig(a) - s) <= 1e-9
        assert a >= s


@HSET
@given(admissible_delays(), st.floats(0.0, 1e4))
def test_arrival_time_solves_any_admissible_delay(sig, s):
    """Also for delays changing nearly as fast as time (|tau'| up to 0.95)."""
    row = pack_signals([sig])[0]
    a = arrival_time(row, s)
    assert abs(a - sig(a) - s) <= 1e-9 * max(1.0, s)
    assert s - 1e-9 <= a <= s + DelayModel.harmonic(sig).bound + 1e-9


def test_arrival_time_is_monotone_in_send_time():
    sig = Harmonic(bias=1.0, terms=((0.45, 2.0, 0.0),))  # |tau'| up to 0.9
    row = pack_signals([sig])[0]
    s = np.linspace(0.0, 20.0, 4001)
    a = np.array([arrival_time(row, float(v)) for v in s])
    assert np.all(np.diff(a) > 0.0)  # FIFO: a later packet never arrives earlier
    np.testing.assert_allclose(a - sig(a), s, atol=1e-12)


def test_arrival_time_constant_delay():
    row = pack_signals([Harmonic.constant(1.5)])[0]
    assert arrival_time(row, 10.0) == 11.5


# --------------------------------------------------------------------------- LossModel


def test_loss_model_mean_loss():
    assert LossModel().mean_loss == 0.0
    assert LossModel(model="bernoulli", p=0.3).mean_loss == 0.3


@pytest.mark.parametrize(
    "pgb, pbg, lg, lb",
    [(0.05, 0.3, 0.0, 1.0), (0.2, 0.2, 0.1, 0.6), (0.01, 0.5, 0.02, 0.9), (1.0, 1.0, 0.0, 1.0)],
)
def test_gilbert_elliott_mean_loss_is_stationary(pgb, pbg, lg, lb):
    m = LossModel(
        model="gilbert_elliott", p_good_bad=pgb, p_bad_good=pbg, loss_good=lg, loss_bad=lb
    )
    pi_bad = pgb / (pgb + pbg)
    assert m.mean_loss == pytest.approx((1 - pi_bad) * lg + pi_bad * lb, rel=1e-14)
    # The stationary distribution of the chain's transition matrix gives the same number.
    trans = np.array([[1 - pgb, pgb], [pbg, 1 - pbg]])
    w, v = np.linalg.eig(trans.T)
    pi = np.real(v[:, np.argmin(np.abs(w - 1))])
    pi = pi / pi.sum()
    assert m.mean_loss == pytest.approx(pi @ [lg, lb], rel=1e-10)


def test_gilbert_elliott_mean_loss_matches_simulated_chain():
    m = LossModel(model="gilbert_elliott", p_good_bad=0.05, p_bad_good=0.25, loss_bad=0.7)
    rng = np.random.default_rng(0)
    n = 200_000
    bad = False
    lost = 0
    u = rng.random((n, 2))
    for k in range(n):
        bad = (u[k, 0] >= m.p_bad_good) if bad else (u[k, 0] < m.p_good_bad)
        lost += u[k, 1] < (m.loss_bad if bad else m.loss_good)
    # Bursty losses: a loose bound (the correlation inflates the variance).
    assert abs(lost / n - m.mean_loss) < 0.01


def test_gilbert_elliott_with_no_transitions_stays_good():
    m = LossModel(model="gilbert_elliott", p_good_bad=0.0, p_bad_good=0.0, loss_good=0.1)
    assert m.mean_loss == 0.1


@pytest.mark.parametrize("name", ["p", "p_good_bad", "p_bad_good", "loss_good", "loss_bad"])
@pytest.mark.parametrize("value", [-0.1, 1.5, math.nan])
def test_loss_probabilities_out_of_range_rejected(name, value):
    with pytest.raises(ValueError, match=f"'{name}'"):
        LossModel(model="gilbert_elliott", **{name: value})


def test_unknown_loss_model_rejected():
    with pytest.raises(ValueError, match="'model'"):
        LossModel(model="sometimes")


# --------------------------------------------------------------------------- LinkConfig / packing


@pytest.mark.parametrize("period", [0.0, -1.0, math.nan, math.inf])
def test_bad_period_rejected(period):
    with pytest.raises(ValueError, match="'period'"):
        LinkConfig(period=period)


def test_period_steps():
    assert LinkConfig().period_steps(0.01) == 1
    assert LinkConfig(period=0.5).period_steps(0.01) == 50
    assert LinkConfig(period=0.001).period_steps(0.01) == 1


def test_pack_links_layout():
    links = [
        LinkConfig(DelayModel.harmonic(TAU_A)),
        LinkConfig(
            DelayModel(model="acoustic", sound_speed=1400.0, processing=0.1, jitter=0.2),
            period=0.25,
            loss=LossModel(model="bernoulli", p=0.2),
        ),
        LinkConfig(
            DelayModel.constant(0.7),
            loss=LossModel(model="gilbert_elliott", p_good_bad=0.1, p_bad_good=0.4, loss_good=0.05),
        ),
    ]
    rows, sigs = cm.pack_links(links, 0.01)
    assert rows.shape == (3, cm.N_LINKROW)
    np.testing.assert_array_equal(rows[:, cm.L_DELAY_MODEL], [0, 1, 0])
    np.testing.assert_array_equal(rows[:, cm.L_PERIOD], [1, 25, 1])
    np.testing.assert_array_equal(rows[:, cm.L_LOSS_MODEL], [0, 1, 2])
    np.testing.assert_allclose(rows[:, cm.L_MAXDELAY], [link.delay.bound for link in links])
    assert rows[1, cm.L_SOUND] == 1400.0
    assert rows[1, cm.L_PROC] == 0.1 and rows[1, cm.L_JITTER] == 0.2
    assert rows[1, cm.L_P] == 0.2
    assert rows[2, cm.L_PGB] == 0.1 and rows[2, cm.L_PBG] == 0.4 and rows[2, cm.L_LG] == 0.05
    np.testing.assert_array_equal(sigs, pack_signals([link.delay.signal for link in links]))
    assert arrival_time(sigs[2], 3.0) == pytest.approx(3.7)


def test_to_dict_forms():
    assert DelayModel.harmonic(TAU_A).to_dict()["bias"] == 2.0
    assert DelayModel(model="acoustic").to_dict()["model"] == "acoustic"
    assert LossModel().to_dict() == {"model": "none"}
    d = LinkConfig(DelayModel.constant(1.0), period=0.5).to_dict()
    assert d["period"] == 0.5 and d["delay"]["bias"] == 1.0


# --------------------------------------------------------------------------- one acoustic delay


def test_the_acoustic_delay_has_one_implementation_and_the_prestart_uses_it():
    """`delay_at_rest` (the kernel's pre-start packets and the pre-start history) is the receive
    time delay's tau(t), or the acoustic model over the initial distance without jitter."""
    d_h = DelayModel.harmonic(TAU_A)
    d_a = DelayModel(model="acoustic", sound_speed=1400.0, processing=0.3, jitter=0.2)
    rows, sigs = cm.pack_links([LinkConfig(d_h), LinkConfig(d_a)], 0.01)
    x0 = np.zeros((1, 3, 10))
    x0[0, 0, :3] = (3.0, -4.0, 12.0)
    x0[0, 1, :3] = (-30.0, 7.0, 1.0)
    link_recv = np.array([2, 2], dtype=np.int64)
    link_send = np.array([0, 1], dtype=np.int64)
    out = np.empty((1, 2))
    cm.prestart_delays(rows[None], sigs[None], x0, link_recv, link_send, np.array([0]), out)
    assert out[0, 0] == TAU_A(0.0)
    dist = float(np.linalg.norm(x0[0, 1, :3] - x0[0, 2, :3]))
    assert out[0, 1] == pytest.approx(0.3 + dist / 1400.0, rel=1e-15)
    assert cm.acoustic_delay(dist, rows[None], 0, 1, 0.0) == out[0, 1]
    assert cm.acoustic_delay(dist, rows[None], 0, 1, 0.5) == pytest.approx(out[0, 1] + 0.1)
    # packets in flight arrive at t + dist / c + processing + jitter u, summed in that order
    for t, u in ((0.0, 0.0), (1.37, 0.25), (123.456, 0.999)):
        want = t + dist / 1400.0 + 0.3 + 0.2 * u
        assert cm.acoustic_arrival(t, dist, rows[None], 0, 1, u) == want


def test_receivers_start_with_the_acoustic_delay_at_rest():
    """Before the first real packet the age is the delay at rest, the same in the pre-start
    history (Python side) and in the kernel's pre-start packets."""
    from auv_formation_env import scenario as scn
    from auv_formation_env.core import Simulation
    from auv_formation_env.estimators import EstimatorConfig

    sc = scn.paper()
    link = LinkConfig(DelayModel(model="acoustic", sound_speed=300.0, processing=0.25, jitter=0.1))
    sc = sc.replace(links=tuple(None if j == 0 else link for _, j in sc.graph.edges))
    sim = Simulation(sc, estimator=EstimatorConfig(kind="delayed"))
    x0 = sc.initial_state()
    for lk in range(sim.n_links):
        i, j = sim.link_recv[lk], sim.link_send[lk]
        tau0 = 0.25 + np.linalg.norm(x0[i, :3] - x0[j, :3]) / 300.0
        assert sim.o_age[0, lk] == pytest.approx(tau0, rel=1e-14)
        assert sim.r_send[0, lk, sim.r_newest[0, lk]] == -sim.o_age[0, lk]


def test_prestart_packets_follow_the_delay_at_rest_until_the_first_real_packet():
    """Before the first real packet arrives, the kernel's pre-start packets (sent on the send
    grid at t - tau(t) < 0) set the newest sample's send time: max(-tau(0), floor((t - tau) /
    period) period), tau the delay at rest of `delay_at_rest` (the pre-start history's)."""
    from auv_formation_env import scenario as scn
    from auv_formation_env.core import Simulation
    from auv_formation_env.estimators import EstimatorConfig

    base = scn.paper()
    for delay in (
        DelayModel(model="acoustic", sound_speed=60.0, processing=0.35, jitter=0.1),
        DelayModel.harmonic(TAU_A),
    ):
        link = LinkConfig(delay, period=0.05)
        sc = base.replace(links=tuple(None if j == 0 else link for _, j in base.graph.edges))
        sim = Simulation(sc, estimator=EstimatorConfig(kind="delayed"))
        per_t = link.period_steps(sim.dt) * sim.dt
        expect = sim.newest_send[0].copy()
        checked = 0
        for _ in range(60):
            sim.advance(1)
            t = sim.t
            for lk in range(sim.n_links):
                if sim.newest_send[0, lk] >= 0.0:
                    continue  # a real packet has arrived
                i, j = int(sim.link_recv[lk]), int(sim.link_send[lk])
                tau = cm.delay_at_rest(sim.lrow, sim.lsig, sim.x0, 0, lk, i, j, t)
                sv = math.floor((t - tau) / per_t + 1e-9) * per_t
                if expect[lk] < sv < 0.0:
                    expect[lk] = sv
                assert sim.newest_send[0, lk] == pytest.approx(expect[lk], abs=1e-12)
                assert sim.o_age[0, lk] == pytest.approx(t - expect[lk], abs=1e-12)
                checked += 1
        assert checked > 100 and np.all(expect > sim.newest_send[0] - 1.0)
