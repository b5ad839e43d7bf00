"""Leader trajectory, formation offsets ``d_ij(t)`` and the communication graph (Section 2.1).

Nodes are ``0`` (the virtual leader) and ``1..N`` (the AUVs). An edge ``(i, j)`` means that AUV
``i`` receives the state of node ``j`` (``a_ij = 1``, ``j`` is a neighbour of ``i``). Positions here
are virtual control points ``y = H(eta)`` (eq. 3), in NED [m].

The formation error of AUV ``i`` (eq. 19) is ``e_i = sum_j a_ij (y_i - y_j - d_ij)``, so
``d_ij`` is where ``i`` should be relative to ``j``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from .checks import is_count, is_positive
from .dynamics import P_ELL
from .signals import Harmonic, pack_signals, sig_value_rate
from .virtual_point import point_kernel_trig

__all__ = [
    "error",
    "references",
    "Graph",
    "Trajectory",
    "paper_leader",
    "paper_graph",
    "paper_offsets",
    "shape_positions",
    "shape_offsets",
    "SHAPES",
]

TimeFunction = Callable[[float], tuple[np.ndarray, np.ndarray]]

#: Rows of a tabulated trajectory and of the per-edge relative terms (``Simulation.o_rel``):
#: 3 positions [m], then 3 velocities [m/s].
TR_POS, TR_VEL = 0, 3


@dataclass(frozen=True)
class Graph:
    """Directed communication graph with the leader ``0`` as root (Assumption 1).

    Attributes:
        n_auv: number of AUVs ``N`` (nodes ``1..N``), >= 1.
        edges: ``(i, j)`` pairs: AUV ``i`` in ``1..N`` receives from node ``j`` in ``0..N``.
    """

    n_auv: int
    edges: tuple[tuple[int, int], ...]

    def __post_init__(self) -> None:
        n = self.n_auv
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"graph: the number of AUVs must be an integer >= 1, got {n!r}")
        edges = []
        for edge in self.edges:
            if len(edge) != 2:
                raise ValueError(f"graph: an edge is (receiver, sender), got {edge!r}")
            i, j = (int(v) for v in edge)
            if not 1 <= i <= n:
                raise ValueError(f"graph: receiver {i} of edge {edge!r} is not an AUV in 1..{n}")
            if not 0 <= j <= n:
                raise ValueError(f"graph: sender {j} of edge {edge!r} is not a node in 0..{n}")
            if i == j:
                raise ValueError(f"graph: self-loop {edge!r}; an AUV is not its own neighbour")
            if (i, j) in edges:
                raise ValueError(f"graph: duplicate edge {edge!r}")
            edges.append((i, j))
        object.__setattr__(self, "n_auv", int(n))
        object.__setattr__(self, "edges", tuple(edges))
        unreachable = self.unreachable()
        if unreachable:
            raise ValueError(
                "graph: every AUV must be reachable from the leader 0 (Assumption 1); "
                f"unreachable AUVs: {unreachable}"
            )

    def unreachable(self) -> list[int]:
        """AUVs with no directed path from the leader."""
        seen = {0}
        frontier = [0]
        out: dict[int, list[int]] = {}
        for i, j in self.edges:
            out.setdefault(j, []).append(i)
        while frontier:
            j = frontier.pop()
            for i in out.get(j, []):
                if i not in seen:
                    seen.add(i)
                    frontier.append(i)
        return [i for i in range(1, self.n_auv + 1) if i not in seen]

    def neighbours(self, i: int) -> list[int]:
        """Neighbours ``B_i`` of AUV ``i``, in edge order."""
        return [j for (r, j) in self.edges if r == i]

    @property
    def degrees(self) -> np.ndarray:
        """``b_i`` ``(N,)``: the number of neighbours of each AUV."""
        b = np.zeros(self.n_auv, dtype=np.int64)
        for i, _ in self.edges:
            b[i - 1] += 1
        return b

    def adjacency(self) -> np.ndarray:
        """``A`` ``(N + 1, N + 1)`` with ``A[i, j] = 1`` for each edge."""
        a = np.zeros((self.n_auv + 1, self.n_auv + 1))
        for i, j in self.edges:
            a[i, j] = 1.0
        return a

    @property
    def leader_edges(self) -> list[int]:
        """Indices (into ``edges``) of the edges from the leader (exact, no delay)."""
        return [k for k, (_, j) in enumerate(self.edges) if j == 0]

    @property
    def auv_edges(self) -> list[int]:
        """Indices (into ``edges``) of the acoustic links between AUVs."""
        return [k for k, (_, j) in enumerate(self.edges) if j != 0]

    @classmethod
    def chain(cls, n: int) -> Graph:
        """``0 -> 1 -> 2 -> ... -> N``."""
        return cls(n, tuple((i, i - 1) for i in range(1, n + 1)))

    @classmethod
    def tree(cls, n: int, fanout: int = 2) -> Graph:
        """A rooted tree: AUV ``i`` listens to AUV ``(i - 2) // fanout + 1`` (AUV 1: the leader)."""
        edges = [(1, 0)] + [(i, (i - 2) // fanout + 1) for i in range(2, n + 1)]
        return cls(n, tuple(edges))

    @classmethod
    def layered(cls, n: int) -> Graph:
        """The paper's pattern generalised: AUV ``i >= 4`` listens to ``i - 2`` and ``i - 1``;
        AUVs 2 and 3 listen to AUV 1, AUV 1 to the leader. For ``N = 4``: the paper's graph
        except that AUV4 listens to 2 and 3 (the paper's)."""
        edges: list[tuple[int, int]] = [(1, 0)]
        for i in range(2, n + 1):
            if i <= 3:
                edges.append((i, 1))
            else:
                edges.extend([(i, i - 2), (i, i - 1)])
        return cls(n, tuple(edges))


@dataclass(frozen=True)
class Trajectory:
    """A 3-axis time signal (a leader path or an offset ``d_ij(t)``), NED [m].

    Either three :class:`Harmonic` signals (evaluated inside the compiled loop), or a Python
    function ``f(t) -> (position (3,), velocity (3,))``, tabulated on the step grid.
    """

    axes: tuple[Harmonic, Harmonic, Harmonic] | None = None
    function: TimeFunction | None = None

    def __post_init__(self) -> None:
        if (self.axes is None) == (self.function is None):
            raise ValueError("a trajectory has either three harmonic axes or a function")
        if self.axes is not None:
            axes = tuple(self.axes)
            if len(axes) != 3 or not all(isinstance(a, Harmonic) for a in axes):
                raise ValueError("a trajectory's axes are three Harmonic signals (x, y, z)")
            object.__setattr__(self, "axes", axes)
        elif not callable(self.function):
            raise ValueError("a trajectory's function must be callable f(t) -> (pos, vel)")

    @classmethod
    def constant(cls, xyz: Sequence[float]) -> Trajectory:
        """A constant 3-vector."""
        if len(xyz) != 3:
            raise ValueError(f"a constant offset has 3 components (x, y, z), got {xyz!r}")
        return cls(axes=tuple(Harmonic.constant(v) for v in xyz))  # type: ignore[arg-type]

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(3,)`` [m] and velocity ``(3,)`` [m/s] at ``t`` [s]."""
        if self.axes is not None:
            pos = np.array([a(t) for a in self.axes], dtype=float)
            vel = np.array([a.rate(t) for a in self.axes], dtype=float)
            return pos, vel
        pos, vel = self.function(t)  # type: ignore[misc]
        pos = np.asarray(pos, dtype=float).reshape(3)
        vel = np.asarray(vel, dtype=float).reshape(3)
        return pos, vel

    @property
    def is_harmonic(self) -> bool:
        """True when the trajectory runs inside the compiled loop."""
        return self.axes is not None

    def packed(self, n_terms: int | None = None) -> np.ndarray:
        """Packed harmonic rows ``(3, 2 + 3K)``; zeros for a function trajectory."""
        if self.axes is None:
            return pack_signals([Harmonic()] * 3, n_terms)
        return pack_signals(self.axes, n_terms)


def paper_leader() -> Trajectory:
    """The paper's leader: ``[50 cos(0.01t) - 50 + 50 sin(0.02t), 50 sin(0.01t) + 50 cos(0.02t)
    - 50, -0.1 t]`` [m]."""
    return Trajectory(
        axes=(
            Harmonic.from_parts(bias=-50.0, cos=[(50.0, 0.01, 0.0)], sin=[(50.0, 0.02, 0.0)]),
            Harmonic.from_parts(bias=-50.0, sin=[(50.0, 0.01, 0.0)], cos=[(50.0, 0.02, 0.0)]),
            Harmonic(slope=-0.1),
        )
    )


def paper_graph() -> Graph:
    """The paper's Figure 5: ``0 -> 1``, ``1 -> 2``, ``1 -> 3``, ``2 -> 4``, ``3 -> 4``."""
    return Graph(4, ((1, 0), (2, 1), (3, 1), (4, 2), (4, 3)))


def paper_offsets() -> tuple[Trajectory, ...]:
    """``d_10, d_21, d_31, d_42, d_43`` of Table 3, in the order of :func:`paper_graph`."""
    w300, w1200 = math.pi / 300.0, math.pi / 1200.0

    def h(bias: float, amp: float = 0.0, w: float = 0.0) -> Harmonic:
        return Harmonic.from_parts(bias=bias, cos=[(amp, w, 0.0)] if amp else [])

    return (
        Trajectory.constant((0.0, 0.0, 0.0)),
        Trajectory(axes=(h(-10.0), h(-5.0, -5.0, w300), h(-1.5, -0.5, w300))),
        Trajectory(axes=(h(10.0), h(-5.0, -5.0, w300), h(0.5, -1.5, w300))),
        Trajectory(axes=(h(8.0), h(0.0, -8.0, w1200), h(1.0, -1.5, w300))),
        Trajectory(axes=(h(-8.0), h(0.0, -8.0, w1200), h(2.0, -1.5, w300))),
    )


SHAPES = ("line", "wedge", "diamond", "circle")


def shape_positions(shape: str, n: int, spacing: float = 8.0) -> np.ndarray:
    """Slot positions ``(n, 3)`` [m] relative to the leader's point for a preset shape.

    ``line``: abreast along east; ``wedge``: a V behind the leader; ``diamond``: rows of a rhombus
    growing then shrinking; ``circle``: a ring of radius ``spacing * n / (2 pi)``. All in the
    horizontal plane, centred on the leader (AUV 1 nearest the leader for ``wedge``).
    """
    if shape not in SHAPES:
        raise ValueError(f"unknown formation shape {shape!r}; allowed: {list(SHAPES)}")
    if not is_count(n):
        raise ValueError(f"a formation needs an integer n >= 1 AUVs, got {n!r}")
    if not is_positive(spacing):
        raise ValueError(f"formation spacing must be > 0 [m], got {spacing!r}")
    pos = np.zeros((n, 3))
    if shape == "line":
        pos[:, 1] = (np.arange(n) - (n - 1) / 2.0) * spacing
    elif shape == "wedge":
        for k in range(n):
            rank, side = (k + 1) // 2, (1 if k % 2 else -1)
            pos[k] = (-rank * spacing, side * rank * spacing if k else 0.0, 0.0)
    elif shape == "diamond":
        width = int(math.ceil(math.sqrt(n)))
        rows: list[int] = list(range(1, width + 1)) + list(range(width - 1, 0, -1))
        k = 0
        for r, count in enumerate(rows):
            for c in range(count):
                if k < n:
                    pos[k] = (-r * spacing, (c - (count - 1) / 2.0) * spacing, 0.0)
                    k += 1
        # Rows may not fill exactly; any remainder goes to an extra row.
        while k < n:
            pos[k] = (-len(rows) * spacing, (k - n / 2.0) * spacing, 0.0)
            k += 1
    else:
        radius = spacing * n / (2.0 * math.pi) if n > 1 else 0.0
        ang = 2.0 * math.pi * np.arange(n) / n
        pos[:, 0] = radius * np.cos(ang)
        pos[:, 1] = radius * np.sin(ang)
    return pos


def shape_offsets(graph: Graph, positions: np.ndarray) -> tuple[Trajectory, ...]:
    """Constant offsets ``d_ij = p_i - p_j`` (``p_0 = 0``, the leader) for each edge."""
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (graph.n_auv, 3):
        raise ValueError(f"positions must be ({graph.n_auv}, 3), got {positions.shape}")
    p = np.vstack([np.zeros(3), positions])
    return tuple(Trajectory.constant(tuple(p[i] - p[j])) for i, j in graph.edges)


# --------------------------------------------------------------------------------------------
# Inside the simulation kernel (inlined into kernel.step_formation)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def references(
    lead_tab: np.ndarray,
    off_tab: np.ndarray,
    leadsig: np.ndarray,
    osig: np.ndarray,
    b: int,
    row: int,
    t: float,
    y0: np.ndarray,
    y0d: np.ndarray,
    offv: np.ndarray,
) -> None:
    """The leader's point ``y0, y0d (3,)`` [m, m/s] and every edge's offset ``d_ij`` and its
    rate ``offv (E, 6)`` of formation ``b`` at ``t`` [s]: from the harmonic rows ``leadsig
    (B, 3, 2 + 3K)`` and ``osig (B, E, 3, 2 + 3K)``, or (when tabulated, non-empty) from row
    ``row`` of ``lead_tab (T, 6)`` and ``off_tab (T, E, 6)``."""
    if lead_tab.shape[0] > 0:
        for c in range(3):
            y0[c] = lead_tab[row, TR_POS + c]
            y0d[c] = lead_tab[row, TR_VEL + c]
    else:
        for c in range(3):
            y0[c], y0d[c] = sig_value_rate(leadsig[b, c], t)
    use_tab = off_tab.shape[0] > 0
    for ed in range(offv.shape[0]):
        for c in range(3):
            if use_tab:
                offv[ed, TR_POS + c] = off_tab[row, ed, TR_POS + c]
                offv[ed, TR_VEL + c] = off_tab[row, ed, TR_VEL + c]
            else:
                offv[ed, TR_POS + c], offv[ed, TR_VEL + c] = sig_value_rate(osig[b, ed, c], t)


@nb.njit(cache=True, inline="always")
def error(
    i: int,
    b: int,
    x: np.ndarray,
    prm: np.ndarray,
    trg: np.ndarray,
    phi: np.ndarray,
    etrig: np.ndarray,
    y0: np.ndarray,
    y0d: np.ndarray,
    offv: np.ndarray,
    auv_ptr: np.ndarray,
    auv_edges: np.ndarray,
    edge_send: np.ndarray,
    edge_link: np.ndarray,
    yi: np.ndarray,
    yid: np.ndarray,
    yh: np.ndarray,
    yhd: np.ndarray,
    yj: np.ndarray,
    yjd: np.ndarray,
    e_seen: np.ndarray,
    e_true: np.ndarray,
    ff: np.ndarray,
    o_rel: np.ndarray,
) -> None:
    """Eq. (19) for AUV ``i`` of formation ``b``: the perceived error ``e_seen[i] = sum_j
    (y_i - y_hat_j - d_ij)`` (neighbours from their links' estimates ``phi (L, 10)``), the true
    one ``e_true[i]`` (true neighbours ``x (B, N, 10)``), the feed-forward ``ff[i] = sum_j
    (y_hat_j_dot + d_ij_dot)`` and per edge ``o_rel[b, ed] = (y_i - y_hat_j - d_ij,
    y_hat_j_dot + d_ij_dot - y_i_dot)`` [m, m/s]. The leader is exact (``y0, y0d``). Virtual
    points by eq. (3) with the cos/sin of pitch and yaw ``trg (N, 4)`` (truth) and ``etrig
    (L, 4)`` (estimates); ``yi .. yjd (3,)`` are scratch (``yi, yid``: AUV ``i``'s point)."""
    point_kernel_trig(
        x[b, i], prm[b, i, P_ELL], trg[i, 0], trg[i, 1], trg[i, 2], trg[i, 3], yi, yid
    )
    for c in range(3):
        e_seen[i, c] = 0.0
        e_true[i, c] = 0.0
        ff[i, c] = 0.0
    for q in range(auv_ptr[i], auv_ptr[i + 1]):
        ed = auv_edges[q]
        j = edge_send[ed]
        if j < 0:
            for c in range(3):
                yh[c] = y0[c]
                yhd[c] = y0d[c]
                yj[c] = y0[c]
        else:
            lk = edge_link[ed]
            point_kernel_trig(
                phi[lk], prm[b, j, P_ELL], etrig[lk, 0], etrig[lk, 1], etrig[lk, 2],
                etrig[lk, 3], yh, yhd,
            )  # fmt: skip
            point_kernel_trig(
                x[b, j], prm[b, j, P_ELL], trg[j, 0], trg[j, 1], trg[j, 2], trg[j, 3],
                yj, yjd,
            )  # fmt: skip
        for c in range(3):
            rel = yi[c] - yh[c] - offv[ed, TR_POS + c]
            e_seen[i, c] += rel
            e_true[i, c] += yi[c] - yj[c] - offv[ed, TR_POS + c]
            ff[i, c] += yhd[c] + offv[ed, TR_VEL + c]
            o_rel[b, ed, TR_POS + c] = rel
            o_rel[b, ed, TR_VEL + c] = yhd[c] + offv[ed, TR_VEL + c] - yid[c]
