"""Tests of auv_formation_env.formation: graph, leader, offsets, preset shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_formation_env import formation as fm
from auv_formation_env.formation import SHAPES, Graph, Trajectory
from auv_formation_env.signals import Harmonic

# --------------------------------------------------------------------------- graph


@pytest.mark.parametrize(
    "n, edges, unreachable",
    [
        (3, ((1, 0), (2, 3), (3, 2)), [2, 3]),
        (4, ((1, 0), (2, 1), (4, 3)), [3, 4]),
        (2, ((2, 1),), [1, 2]),  # no edge from the leader at all
        (2, ((1, 0), (1, 2)), [2]),  # 2 only sends, never receives
    ],
)
def test_unreachable_auvs_are_named(n, edges, unreachable):
    with pytest.raises(ValueError, match="reachable") as info:
        Graph(n, edges)
    assert f"unreachable AUVs: {unreachable}" in str(info.value)


@pytest.mark.parametrize(
    "n, edges, match",
    [
        (0, (), "number of AUVs"),
        (2, ((1, 0), (3, 1)), "receiver 3"),
        (2, ((1, 0), (2, 5)), "sender 5"),
        (2, ((1, 0), (2, 2)), "self-loop"),
        (2, ((1, 0), (2, 1), (2, 1)), "duplicate"),
        (2, ((1, 0), (2, 1, 0)), "edge"),
        (2, ((0, 1), (1, 0), (2, 1)), "receiver 0"),
    ],
)
def test_invalid_graphs_raise(n, edges, match):
    with pytest.raises(ValueError, match=match):
        Graph(n, edges)


def test_paper_graph():
    g = fm.paper_graph()
    assert g.n_auv == 4
    assert g.edges == ((1, 0), (2, 1), (3, 1), (4, 2), (4, 3))
    np.testing.assert_array_equal(g.degrees, [1, 1, 1, 2])  # b4 = 2
    assert g.neighbours(4) == [2, 3]
    assert g.neighbours(1) == [0]
    assert g.leader_edges == [0]
    assert g.auv_edges == [1, 2, 3, 4]
    a = g.adjacency()
    assert a.shape == (5, 5)
    assert a.sum() == 5 and a[4, 2] == 1 and a[4, 3] == 1 and a[1, 0] == 1 and a[0].sum() == 0
    np.testing.assert_array_equal(a.sum(axis=1)[1:], g.degrees)
    assert g.unreachable() == []
    assert Graph.layered(4).edges == g.edges


@pytest.mark.parametrize("n", range(1, 17))
def test_generated_graphs_are_rooted(n):
    for g in (Graph.chain(n), Graph.tree(n), Graph.tree(n, 3), Graph.layered(n)):
        assert g.n_auv == n
        assert g.unreachable() == []
        assert np.all(g.degrees >= 1)
    assert Graph.chain(n).edges == tuple((i, i - 1) for i in range(1, n + 1))


# --------------------------------------------------------------------------- trajectories


def _check_velocity(traj: Trajectory, times, h=1e-4, tol=1e-7):
    for t in times:
        pos_p, _ = traj(t + h)
        pos_m, _ = traj(t - h)
        _, vel = traj(t)
        np.testing.assert_allclose(vel, (pos_p - pos_m) / (2 * h), atol=tol)


TIMES = [0.0, 1.0, 17.3, 150.0, 299.9, 600.0, 1234.5]


def test_paper_leader_velocity_equals_finite_difference():
    _check_velocity(fm.paper_leader(), TIMES)


@pytest.mark.parametrize("k", range(5))
def test_paper_offsets_velocity_equals_finite_difference(k):
    _check_velocity(fm.paper_offsets()[k], TIMES)


def test_paper_leader_values():
    leader = fm.paper_leader()
    pos, vel = leader(0.0)
    np.testing.assert_allclose(pos, [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(vel, [1.0, 0.5, -0.1], atol=1e-12)
    t = 123.4
    expected = [
        50 * math.cos(0.01 * t) - 50 + 50 * math.sin(0.02 * t),
        50 * math.sin(0.01 * t) + 50 * math.cos(0.02 * t) - 50,
        -0.1 * t,
    ]
    np.testing.assert_allclose(leader(t)[0], expected, rtol=1e-12, atol=1e-12)


def test_paper_offsets_values():
    offs = fm.paper_offsets()
    assert len(offs) == len(fm.paper_graph().edges)
    for t in (0.0, 75.0, 300.0):
        c300, c1200 = math.cos(math.pi * t / 300), math.cos(math.pi * t / 1200)
        expected = [
            [0, 0, 0],
            [-10, -5 * c300 - 5, -0.5 * c300 - 1.5],
            [10, -5 * c300 - 5, -1.5 * c300 + 0.5],
            [8, -8 * c1200, -1.5 * c300 + 1],
            [-8, -8 * c1200, -1.5 * c300 + 2],
        ]
        got = [o(t)[0] for o in offs]
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_function_trajectory():
    def f(t):
        return np.array([t, 2 * t, 3.0]), np.array([1.0, 2.0, 0.0])

    traj = Trajectory(function=f)
    assert not traj.is_harmonic
    pos, vel = traj(2.0)
    np.testing.assert_array_equal(pos, [2.0, 4.0, 3.0])
    np.testing.assert_array_equal(traj.packed(), np.zeros((3, 2)))
    assert fm.paper_leader().is_harmonic
    assert fm.paper_leader().packed().shape[0] == 3


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"axes": (Harmonic(),) * 3, "function": lambda t: (np.zeros(3), np.zeros(3))},
        {"axes": (Harmonic(),) * 2},
        {"function": 3},
    ],
)
def test_invalid_trajectory_raises(kwargs):
    with pytest.raises(ValueError, match="trajectory"):
        Trajectory(**kwargs)


def test_constant_trajectory():
    pos, vel = Trajectory.constant((1.0, -2.0, 3.0))(55.0)
    np.testing.assert_array_equal(pos, [1.0, -2.0, 3.0])
    np.testing.assert_array_equal(vel, np.zeros(3))
    with pytest.raises(ValueError, match="3 components"):
        Trajectory.constant((1.0, 2.0))


# --------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("n", range(1, 17))
def test_shape_slots_are_distinct(shape, n):
    spacing = 8.0
    pos = fm.shape_positions(shape, n, spacing)
    assert pos.shape == (n, 3)
    assert np.all(np.isfinite(pos))
    assert np.all(pos[:, 2] == 0.0)  # horizontal plane
    if n > 1:
        dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        dist[np.diag_indices(n)] = np.inf
        assert dist.min() >= spacing / 2


@pytest.mark.parametrize("shape", SHAPES)
def test_shape_positions_scale_with_spacing(shape):
    np.testing.assert_allclose(
        fm.shape_positions(shape, 7, 3.0), fm.shape_positions(shape, 7, 1.0) * 3.0
    )


def test_shape_offsets_are_position_differences():
    for graph in (fm.paper_graph(), Graph.tree(9), Graph.layered(7), Graph.chain(5)):
        for shape in SHAPES:
            pos = fm.shape_positions(shape, graph.n_auv, 6.0)
            offs = fm.shape_offsets(graph, pos)
            assert len(offs) == len(graph.edges)
            p = np.vstack([np.zeros(3), pos])
            for (i, j), off in zip(graph.edges, offs, strict=True):
                d, dv = off(10.0)
                np.testing.assert_allclose(d, p[i] - p[j], atol=1e-12)
                np.testing.assert_array_equal(dv, np.zeros(3))


def test_shape_offsets_wrong_positions_shape():
    with pytest.raises(ValueError, match="positions"):
        fm.shape_offsets(fm.paper_graph(), np.zeros((3, 3)))


def test_unknown_shape_lists_allowed():
    with pytest.raises(ValueError, match="unknown formation shape") as info:
        fm.shape_positions("hexagon", 4)
    for shape in SHAPES:
        assert shape in str(info.value)


@pytest.mark.parametrize("n, spacing, match", [(0, 8.0, "n >= 1"), (3, 0.0, "spacing")])
def test_bad_shape_arguments(n, spacing, match):
    with pytest.raises(ValueError, match=match):
        fm.shape_positions("line", n, spacing)
