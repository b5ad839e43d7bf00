"""The batched closed-loop core: links, determinism, batch == loop, errors."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from auv_formation_env import scenario as scn
from auv_formation_env.communication import DelayModel, LinkConfig, LossModel
from auv_formation_env.controllers import ControllerConfig
from auv_formation_env.core import Simulation
from auv_formation_env.disturbances import Disturbance
from auv_formation_env.dynamics import P_ELL
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.layout import LK_DELIV, LK_LOST, LK_OVER, LK_SENT
from auv_formation_env.state import Records

PAPER = scn.paper()


def with_links(base, link: LinkConfig, **kw):
    links = tuple(None if j == 0 else link for _, j in base.graph.edges)
    return base.replace(links=links, **kw)


def lossy(p=0.3, **kw):
    link = LinkConfig(
        DelayModel.constant(0.8),
        loss=LossModel(model="gilbert_elliott", p_good_bad=0.05, p_bad_good=0.3, loss_bad=0.8),
    )
    dist = Disturbance(
        channels=Disturbance.paper().channels, gm_sigma=(2.0, 1.0, 0.5, 0.5, 0.5), gm_tau=10.0
    )
    return with_links(PAPER, link, disturbance=dist, **kw)


def recorded(sim: Simulation, n: int, every: int = 1) -> Records:
    return sim.run(n_steps=n, record_every=every)


# ----------------------------------------------------------------------------- links


def test_lossless_delayed_link_returns_state_at_t_minus_tau():
    sim = Simulation(PAPER, estimator=EstimatorConfig(kind="delayed"))
    rec = recorded(sim, 1500)
    t = rec.t
    wave = 0.25 * np.cos(math.pi * t / 600.0)
    for lk, j in enumerate(sim.link_send):
        tau = 2.0 - wave if lk < 2 else 1.5 + wave  # tau21 = tau31, tau42 = tau43
        age = rec.age[0, :, lk]
        # to the step's resolution: the newest sample was sent at t - tau(t), on the step grid
        assert np.all(age >= tau - 1e-9)
        assert np.all(age <= tau + sim.dt + 1e-9)
        send_step = np.rint((t - age) / sim.dt).astype(int)
        later = send_step >= 0
        assert later.sum() > 1000
        # the estimate is the sender's recorded state at the send step (the records hold
        # estimate - truth, so compare to rounding)
        est = rec.pred_error[0, :, lk] + rec.state[0, :, j]
        np.testing.assert_allclose(est[later], rec.state[0, send_step[later], j], atol=1e-12)
        # before the first message: the sender's initial state (it rested before t = 0)
        first = np.broadcast_to(rec.state[0, 0, j], est[~later].shape)
        np.testing.assert_allclose(est[~later], first, atol=1e-12)


def test_loss_keeps_newest_sample_and_its_age():
    link = LinkConfig(DelayModel.constant(0.5), loss=LossModel(model="bernoulli", p=0.5))
    sc = with_links(PAPER, link)
    sim = Simulation(sc, estimator=EstimatorConfig(kind="delayed"), seeds=[3])
    rec = recorded(sim, 3000)
    age = rec.age[0, :, 0]
    d_age = np.diff(age)
    # the age grows by one step (nothing new) or not at all or drops (a newer sample arrived)
    grows = np.isclose(d_age, sim.dt)
    assert np.all(grows | (d_age <= 1e-9))
    assert 0.3 < grows.mean() < 0.7
    assert age.min() >= 0.5 - 1e-9
    t = rec.t
    send_step = np.rint((t - age) / sim.dt).astype(int)
    ok = send_step >= 0
    est = rec.pred_error[0, :, 0] + rec.state[0, :, 0]
    np.testing.assert_allclose(est[ok], rec.state[0, send_step[ok], 0], atol=1e-12)
    lk = sim.lacc[0, 0]
    assert abs(lk[LK_LOST] / lk[LK_SENT] - 0.5) < 0.03
    # delivered = sent - lost - dropped - in flight
    assert lk[LK_DELIV] == lk[LK_SENT] - lk[LK_LOST] - lk[LK_OVER] - sim.q_cnt[0, 0]


def test_gilbert_elliott_losses_are_bursty_with_the_stationary_rate():
    loss = LossModel(model="gilbert_elliott", p_good_bad=0.02, p_bad_good=0.2, loss_bad=1.0)
    sc = with_links(PAPER, LinkConfig(DelayModel.constant(0.1), loss=loss))
    sim = Simulation(sc, estimator=EstimatorConfig(kind="delayed"), batch=8)
    sim.advance(20000)
    lacc = sim.lacc
    rate = lacc[..., LK_LOST].sum() / lacc[..., LK_SENT].sum()
    assert abs(rate - loss.mean_loss) < 0.02
    # bursts: long gaps (5+ packets) are far more frequent than with independent losses at
    # the same rate (mean burst 1 / p_bad_good = 5 packets vs 1 / (1 - rate) = 1.1)
    bern = with_links(
        PAPER, LinkConfig(DelayModel.constant(0.1), loss=LossModel(model="bernoulli", p=rate))
    )
    gaps = []
    for case in (sc, bern):
        rec = Simulation(case, estimator=EstimatorConfig(kind="delayed")).run(10000)
        gaps.append(np.mean(rec.age[0, :, 0] > 0.1 + 5 * sim.dt + 1e-9))
    assert gaps[0] > 10 * gaps[1]
    assert gaps[0] > 0.015  # expected ~0.03: 0.018 bursts per step x E[max(0, L - 5)] = 1.6


def test_message_period_sets_the_age_cycle():
    link = LinkConfig(DelayModel.constant(0.3), period=0.5)
    sim = Simulation(with_links(PAPER, link), estimator=EstimatorConfig(kind="delayed"))
    rec = recorded(sim, 2000)
    age = rec.age[0, 100:, 0]
    assert age.min() == pytest.approx(0.3, abs=1e-9)
    assert age.max() == pytest.approx(0.3 + 0.5 - sim.dt, abs=1e-9)


def test_zero_delay_delayed_estimator_equals_oracle_bit_for_bit():
    sc = with_links(PAPER, LinkConfig(DelayModel.constant(0.0)))
    a = Simulation(sc, estimator=EstimatorConfig(kind="delayed"))
    b = Simulation(sc, estimator=EstimatorConfig(kind="oracle"))
    a.advance(2000)
    b.advance(2000)
    np.testing.assert_array_equal(a.state, b.state)


def test_acoustic_delay_is_distance_over_sound_speed_plus_latency():
    link = LinkConfig(DelayModel(model="acoustic", sound_speed=1500.0, processing=0.4, jitter=0.2))
    sim = Simulation(with_links(PAPER, link), estimator=EstimatorConfig(kind="delayed"))
    rec = recorded(sim, 3000)
    dist = np.linalg.norm(rec.state[0, :, 1, :3] - rec.state[0, :, 0, :3], axis=-1)
    age = rec.age[0, 500:, 0]
    lo = 0.4 + dist[500:] / 1500.0 - 0.05
    assert np.all(age >= lo)
    assert np.all(age <= 0.4 + 0.2 + dist.max() / 1500.0 + 2 * sim.dt + 1e-9)
    assert age.max() - age.min() > 0.05  # jitter visible


# ----------------------------------------------------------------------------- determinism


def test_same_seed_same_trajectory_and_different_seed_differs():
    sc = lossy()
    a, b, c = (Simulation(sc, seeds=[s]) for s in (5, 5, 6))
    for sim in (a, b, c):
        sim.advance(1500)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.gm_state, b.gm_state)
    np.testing.assert_array_equal(a.lacc, b.lacc)
    assert not np.array_equal(a.state, c.state)
    assert not np.array_equal(a.lacc[..., 1], c.lacc[..., 1])


def test_batched_equals_looped_bit_for_bit():
    sc = lossy()
    seeds = [11, 12, 13]
    batch = Simulation(sc, batch=3, seeds=seeds)
    batch.advance(700)
    batch.advance(300, action=None)
    for k, s in enumerate(seeds):
        one = Simulation(sc, seeds=[s])
        one.advance(1000)
        np.testing.assert_array_equal(batch.state[k], one.state[0])
        np.testing.assert_array_equal(batch.acc[k], one.acc[0])


def test_thread_count_does_not_change_results():
    sc = lossy()
    ref = Simulation(sc, batch=4, seeds=[1, 2, 3, 4])
    ref.advance(500)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = Simulation(sc, batch=4, seeds=[1, 2, 3, 4])
        one.advance(500)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(ref.state, one.state)


def test_chunking_does_not_change_results():
    a = Simulation(lossy(), seeds=[2])
    b = Simulation(lossy(), seeds=[2])
    a.advance(900)
    for _ in range(9):
        b.advance(100)
    np.testing.assert_array_equal(a.state, b.state)


def test_residual_zero_equals_reference():
    a = Simulation(PAPER, mode="reference")
    b = Simulation(PAPER, mode="residual")
    a.advance(800)
    b.advance(800, action=np.zeros((1, 4, 3)))
    np.testing.assert_array_equal(a.state, b.state)


def test_residual_action_changes_the_command():
    sim = Simulation(PAPER, mode="residual", controller=ControllerConfig(kind="none"))
    sim.advance(1, action=np.full((1, 4, 3), 5.0))
    np.testing.assert_allclose(sim.o_cmd[0], 5.0)
    # without a controller: no reference command, W1 reports the perceived error, no zetas
    sim.advance(3, action=np.full((1, 4, 3), 5.0))
    np.testing.assert_array_equal(sim.u_ref, 0.0)
    np.testing.assert_array_equal(sim.o_w1, sim.o_seen)
    np.testing.assert_array_equal(sim.o_zeta, 0.0)


@pytest.mark.long
def test_user_function_leader_equals_harmonic_leader():
    lead = PAPER.leader
    from auv_formation_env.formation import Trajectory

    fn = Trajectory(function=lambda t: lead(t))
    a = Simulation(PAPER, estimator=EstimatorConfig(kind="oracle"))
    b = Simulation(PAPER.replace(leader=fn), estimator=EstimatorConfig(kind="oracle"))
    a.advance(500)
    b.advance(500)
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-9)


def test_per_edge_relative_errors_sum_to_the_perceived_error_and_match_numpy():
    # o_rel[b, e] = (y_i - y_hat_j - d_ij, y_hat_j_dot + d_ij_dot - y_i_dot) per graph edge,
    # from the same phase A as the controllers; checked against the numpy virtual point with the
    # estimates the kernel reports (o_est), the leader and the offsets.
    from auv_formation_env.virtual_point import point, point_rate

    sim = Simulation(lossy(), batch=2, seeds=[0, 1])
    sim.advance(437)
    t = sim.t
    ell = sim.prm[0, :, P_ELL]
    y, yd = point(sim.x[0, :, :5], ell), point_rate(sim.x[0], ell)
    lead, lead_d = PAPER.leader(t)
    seen = np.zeros((PAPER.n_auv, 3))
    for ed, (i, j) in enumerate(PAPER.graph.edges):
        d, dd = PAPER.offsets[ed](t)
        if j == 0:
            yh, yhd = lead, lead_d
        else:
            lk = int(sim.edge_link[ed])
            yh = point(sim.o_est[0, lk, :5], ell[j - 1])
            yhd = point_rate(sim.o_est[0, lk], ell[j - 1])
        np.testing.assert_allclose(sim.o_rel[0, ed, :3], y[i - 1] - yh - d, atol=1e-9)
        np.testing.assert_allclose(sim.o_rel[0, ed, 3:], yhd + dd - yd[i - 1], atol=1e-9)
        seen[i - 1] += sim.o_rel[0, ed, :3]
    np.testing.assert_allclose(seen, sim.o_seen[0], rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- errors


def test_divergence_is_reported_not_propagated():
    sim = Simulation(PAPER, mode="direct", controller=ControllerConfig(kind="none"))
    action = np.zeros((1, 4, 3))
    action[..., 1] = 50.0  # full pitch moment beats the restoring moment: pitch runs to 90 deg
    with pytest.raises(FloatingPointError, match="diverged"):
        for _ in range(100):
            sim.advance(100, action=action)
            sim.check()
    assert np.all(np.isfinite(sim.state))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(batch=0), "batch"),
        (dict(batch=1.5), "batch must be an integer"),
        (dict(batch=True), "batch must be an integer"),
        (dict(max_steps=0), "max_steps must be an integer"),
        (dict(max_steps=2.5), "max_steps must be an integer"),
        (dict(mode="bogus"), "mode"),
        (dict(seeds=[1, 2]), "seeds"),
    ],
)
def test_bad_construction_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Simulation(PAPER, **kwargs)


def test_bad_actions():
    sim = Simulation(PAPER, mode="residual")
    with pytest.raises(ValueError, match="shape"):
        sim.advance(1, action=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN"):
        sim.advance(1, action=np.full((1, 4, 3), np.nan))
    with pytest.raises(ValueError, match="n_steps"):
        sim.advance(0)
    # a float or a string step count was truncated (1.5 -> 1) or failed deep in int()
    for bad in (1.5, "3", True):
        with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
            sim.advance(bad)
    for bad in (0, -1, 2.0):
        with pytest.raises(ValueError, match="record_every must be an integer >= 1"):
            sim.advance(1, record_every=bad)
        with pytest.raises(ValueError, match="record_every must be an integer >= 1"):
            sim.run(n_steps=10, record_every=bad)
    with pytest.raises(ValueError, match="n_steps must be an integer >= 1 or None"):
        sim.run(n_steps=10.0)
    assert sim.k == 0  # nothing refused was stepped


def test_bad_initial_states():
    sim = Simulation(PAPER)
    with pytest.raises(ValueError, match="initial_states"):
        sim.reset(initial_states=np.zeros((1, 3, 10)))
    bad = np.zeros((1, 4, 10))
    bad[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        sim.reset(initial_states=bad)


def test_records_shapes_and_times():
    sim = Simulation(PAPER)
    rec = sim.run(n_steps=100, record_every=10)
    assert rec.t.shape == (11,)
    np.testing.assert_allclose(rec.t, np.arange(11) * 0.1)
    assert rec.state.shape == (1, 11, 4, 10)
    assert rec.pred_error.shape == (1, 11, 4, 10)
    # the first record is the initial state and error
    np.testing.assert_array_equal(rec.state[0, 0], PAPER.initial_state())
    assert np.abs(rec.error[0, 0]).sum(axis=0) == pytest.approx([7.43, 6.0, 4.0], abs=1e-9)


def test_partial_reset_restarts_only_the_chosen_formations():
    sc = lossy()
    a = Simulation(sc, batch=3, seeds=[1, 2, 3])
    ref = Simulation(sc, batch=3, seeds=[1, 2, 3])
    a.advance(300)
    ref.advance(300)
    a.reset(seeds=[9], only=[1])
    assert a.step_index.tolist() == [300, 0, 300]
    a.advance(200)
    ref.advance(200)
    np.testing.assert_array_equal(a.state[[0, 2]], ref.state[[0, 2]])
    fresh = Simulation(sc, seeds=[9])
    fresh.advance(200)
    np.testing.assert_array_equal(a.state[1], fresh.state[0])
    assert a.times[1] == pytest.approx(2.0)


def test_set_scenario_swaps_one_formation():
    slow = with_links(PAPER, LinkConfig(DelayModel.constant(2.5)))
    sim = Simulation([PAPER, PAPER], buffer_delay=3.0)
    sim.set_scenario(1, slow)
    sim.reset()
    sim.advance(100)
    ref = Simulation(slow)
    ref.advance(100)
    np.testing.assert_array_equal(sim.state[1], ref.state[0])
    too_slow = with_links(PAPER, LinkConfig(DelayModel.constant(5.0)))
    with pytest.raises(ValueError, match="exceeds"):
        sim.set_scenario(0, too_slow)
    with pytest.raises(ValueError, match="graph"):
        sim.set_scenario(0, scn.generate(3))


def test_atomic_writes_leave_no_partial_file(tmp_path, monkeypatch):
    from auv_formation_env import atomic

    target = tmp_path / "metrics.json"
    atomic.write_text(target, "old")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic.write_text(target, "new but interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]  # no temporary left


def test_metrics_of_a_diverged_formation_do_not_depend_on_the_batch():
    from auv_formation_env.runner import summarize

    sim = Simulation(PAPER, batch=2, mode="direct", controller=ControllerConfig(kind="none"))
    action = np.zeros((2, 4, 3))
    action[1, :, 1] = 50.0  # formation 1 pitches over, formation 0 does not
    for _ in range(40):
        sim.advance(100, action=action)
    alone = Simulation(PAPER, mode="direct", controller=ControllerConfig(kind="none"), seeds=[1])
    for _ in range(40):
        alone.advance(100, action=action[1:])
    assert sim.status[1] >= 0 and sim.status[0] < 0
    assert summarize(sim, 1) == summarize(alone, 0)


@pytest.mark.parametrize("bad", [[2**63], [2**62], [-1], [1.5]])
def test_simulation_reset_refuses_seeds_out_of_range(bad):
    """Seeds are bounded as everywhere else (checks.is_seed): 2**63 used to wrap to a negative
    int64 in the seed streams."""
    sim = Simulation(scn.paper())
    x0 = sim.state.copy()
    with pytest.raises(ValueError, match=r"< 2\*\*62"):
        sim.reset(seeds=bad)
    np.testing.assert_array_equal(sim.state, x0)
    sim.reset(seeds=[2**62 - 1])  # the largest allowed


# ----------------------------------------------------------------------------- kernel groups


def test_kernel_unpacks_every_group_by_the_names_of_its_fields():
    """The compiled body takes its arrays in named groups (kernel.KERNEL_GROUPS), taken from the
    Simulation by attribute name, and unpacks each by position: ``name = groups[i]`` must be
    group ``i``, every ``name = group[k]`` (or ``borrow(group[k])``) field ``k`` of the group,
    and no group may be reached otherwise."""
    import ast
    import dataclasses
    import inspect
    import textwrap

    from auv_formation_env import kernel

    fn = ast.parse(textwrap.dedent(inspect.getsource(kernel.step_formation.py_func))).body[0]
    assert [a.arg for a in fn.args.args] == ["b", "groups"]
    groups = set(kernel.KERNEL_GROUPS)
    order, unpacked = [], []
    for node in ast.walk(fn):
        if not isinstance(node, ast.Assign):
            continue
        value = node.value
        if isinstance(value, ast.Call) and getattr(value.func, "id", "") == "borrow":
            (value,) = value.args
        if not isinstance(value, ast.Subscript) or not isinstance(value.value, ast.Name):
            continue
        if not isinstance(value.slice, ast.Constant):
            continue  # a view of a local array (e.g. a formation's row), not a group
        (target,) = node.targets
        k = value.slice.value
        if value.value.id == "groups":
            order.append((k, target.id))
        elif value.value.id in groups:
            assert isinstance(target, ast.Name) and isinstance(k, int)
            assert kernel.KERNEL_GROUPS[value.value.id][k] == target.id, (value.value.id, k)
            unpacked.append((value.value.id, k))
    assert order == list(enumerate(kernel.KERNEL_GROUPS))
    # each use of a group's name is one of those statements, each field at most once
    uses = [n for n in ast.walk(fn) if isinstance(n, ast.Name) and n.id in groups]
    assert len(uses) == len(unpacked) + len(order)
    assert len(unpacked) == len(set(unpacked))
    assert {g for g, _ in unpacked} == groups  # every group is read
    rec = tuple("rec_" + f.name for f in dataclasses.fields(Records))
    assert kernel.KERNEL_GROUPS["rec"] == rec
    run = inspect.signature(kernel._run_group).parameters
    assert tuple(run) == kernel.KERNEL_GROUPS["run"]
    assert kernel._run_group(*range(len(run))) == tuple(range(len(run)))


def test_scratch_layout_fits_the_body():
    """scratch_size is what the body carves: the right size steps, a buffer one element short
    is refused with a clear error (the body never writes outside it)."""

    sim = Simulation(lossy(), batch=1)
    sim.advance(3)
    assert sim.k == 3
    short = Simulation(lossy(), batch=1)
    short.work_f = short.work_f[:, :-1].copy()
    short._take_groups()
    short._body = None
    with pytest.raises(ValueError, match="work buffers are not sized by scratch_size"):
        short.advance(3)


def test_kernel_groups_hold_the_simulation_arrays():
    """The groups are taken once, by name; the state is only ever changed in place."""
    from auv_formation_env import kernel

    def check(sim):
        assert len(sim._groups) == len(kernel._GET)
        for group, g in zip(sim._groups, kernel._GET, strict=True):
            assert g in kernel.KERNEL_GROUPS
            for arr, name in zip(group, kernel.KERNEL_GROUPS[g], strict=True):
                assert arr is getattr(sim, name), name

    sim = Simulation(lossy(), batch=2)
    check(sim)
    sim.advance(20, action=np.ones((2, 4, 3)))
    sim.reset(only=[1])
    sim.set_scenario(0, lossy(seed=4))
    sim.reset()
    check(sim)


def test_advance_with_u_ext_is_advance_with_that_input():
    """The envs' public entry (inputs written in place first) gives advance's bits."""
    a, b = Simulation(lossy(), batch=2), Simulation(lossy(), batch=2)
    u = np.random.default_rng(3).uniform(-20, 20, (2, 4, 3))
    a.advance(7, action=u)
    b.u_ext[...] = u
    b.advance_with_u_ext(7)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.x.tobytes() == b.x.tobytes()
    with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
        b.advance_with_u_ext(0)
