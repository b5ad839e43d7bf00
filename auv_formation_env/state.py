"""The mutable state of a :class:`~auv_formation_env.core.Simulation`, named once.

Each group of arrays the compiled kernel changes is a dataclass here: its fields are the arrays
(in the kernel's argument order), each with its shape, dtype and value after a reset in the
field's metadata and a row of its class docstring's table (shape, unit, meaning; a test ties the
tables to the fields). ``Simulation`` allocates every group with ``zeros(sizes)``, restarts
formations with ``clear(sel)`` and exposes each array under its field name;
:data:`~auv_formation_env.kernel.KERNEL_GROUPS` takes the field order, and the kernel unpacks
the same order by position (tests/test_core.py ties the
unpacked names to the fields).

Shapes use ``B`` formations, ``N`` AUVs, ``L`` AUV-to-AUV links, ``E`` edges of the graph
(leader edges included), ``Q`` packet-queue slots and ``R`` received-history slots per link,
``P`` the estimator's AR order; integers are literal sizes. "state" in a unit column means a
state's ``[x, y, z, theta, psi, u, v, w, q, r]`` (m, rad, m/s, rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .dynamics import N_STATE
from .layout import N_ACC, N_FACC, N_LACC

__all__ = [
    "Records",
    "Sizes",
    "Plant",
    "ControlState",
    "LinkState",
    "EstimatorState",
    "Outputs",
    "GROUPS",
]


@dataclass(frozen=True)
class Sizes:
    """The sizes the shapes name (the module docstring)."""

    B: int
    N: int
    L: int
    E: int
    Q: int
    R: int
    P: int


def _array(shape: tuple, dtype: Any = np.float64, reset: float | None = 0.0) -> Any:
    """A state array's field: ``shape`` in :class:`Sizes` names and integers, its dtype, and
    the value a reset writes into a restarted formation's rows (None: the reset computes it)."""
    return field(metadata={"shape": shape, "dtype": dtype, "reset": reset})


class _Group:
    """``zeros``, ``clear`` and ``names`` of a state group (a dataclass of arrays)."""

    @classmethod
    def zeros(cls, sizes: Sizes):
        """Every array allocated for ``sizes``, filled with its reset value (0 where the reset
        computes it)."""
        out = {}
        for f in fields(cls):  # type: ignore[arg-type]
            dims = f.metadata["shape"]
            shape = tuple(getattr(sizes, d) if isinstance(d, str) else d for d in dims)
            fill = f.metadata["reset"]
            out[f.name] = np.full(shape, 0 if fill is None else fill, dtype=f.metadata["dtype"])
        return cls(**out)

    def clear(self, sel: np.ndarray) -> None:
        """Write each array's reset value into the rows ``sel`` (indices along ``B``); arrays
        whose reset is computed (metadata ``reset=None``) are left to the caller."""
        for f in fields(self):  # type: ignore[arg-type]
            fill = f.metadata["reset"]
            if fill is not None:
                getattr(self, f.name)[sel] = fill

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The field names, in the kernel's order."""
        return tuple(f.name for f in fields(cls))  # type: ignore[arg-type]


@dataclass
class Plant(_Group):
    """The vehicles (group ``plant``).

    | array | shape | unit | meaning |
    |---|---|---|---|
    | `x` | `(B, N, 10)` | state | true states `[eta, nu]` |
    | `x0` | `(B, N, 10)` | state | initial states (the pre-start history's senders rest there) |
    | `u_ext` | `(B, N, 3)` | N, N m, N m | external input: the action (residual or direct mode) |
    | `gm_state` | `(B, N, 5)` | N, N m | Gauss-Markov current forces per AUV and channel |
    | `status` | `(B,)` | step | -1 while finite, else the step whose state diverged |
    """

    x: np.ndarray = _array(("B", "N", 10), reset=None)
    x0: np.ndarray = _array(("B", "N", 10), reset=None)
    u_ext: np.ndarray = _array(("B", "N", 3))
    gm_state: np.ndarray = _array(("B", "N", 5))
    status: np.ndarray = _array(("B",), np.int64, -1)


@dataclass
class ControlState(_Group):
    """The reference controller's state (group ``control``).

    | array | shape | unit | meaning |
    |---|---|---|---|
    | `u_ref` | `(B, N, 3)` | N, N m, N m | the reference controller's command of the step |
    | `g0` | `(B, N, 3, 2)` | m | the controller's funnel: initial half-widths (upper, lower) |
    | `g0_scored` | `(B, N, 3, 2)` | m | the scored funnel: the same, from the true initial error |
    | `zeta0` | `(B, N, 3)` | m/s, rad/s, rad/s | Levant differentiator's estimate of zeta (26) |
    | `zeta1` | `(B, N, 3)` | m/s^2, rad/s^2, rad/s^2 | its second state |
    | `fresh` | `(B, N)` | s | when the AUV had heard all neighbours since the start (-1: not yet) |
    | `recovered_at` | `(B, N, 3)` | s | funnel time of each channel's last recovery (0: none) |
    | `aw` | `(B, N)` | m | anti-windup widening of the AUV's funnel (guards) |
    """

    u_ref: np.ndarray = _array(("B", "N", 3))
    g0: np.ndarray = _array(("B", "N", 3, 2))
    g0_scored: np.ndarray = _array(("B", "N", 3, 2))
    zeta0: np.ndarray = _array(("B", "N", 3))
    zeta1: np.ndarray = _array(("B", "N", 3))
    fresh: np.ndarray = _array(("B", "N"), reset=-1.0)
    recovered_at: np.ndarray = _array(("B", "N", 3))
    aw: np.ndarray = _array(("B", "N"))


@dataclass
class LinkState(_Group):
    """The acoustic links (group ``links``): packets in flight (a FIFO queue per link), what
    the receiver has (its received history and newest sample).

    | array | shape | unit | meaning |
    |---|---|---|---|
    | `q_state` | `(B, L, Q, 10)` | state | packets in flight: the sender's state when sent |
    | `q_send` | `(B, L, Q)` | s | their send times |
    | `q_arr` | `(B, L, Q)` | s | their arrival times |
    | `q_head` | `(B, L)` | - | queue slot of the oldest packet in flight |
    | `q_cnt` | `(B, L)` | - | packets in flight |
    | `last_arr` | `(B, L)` | s | arrival time of the newest packet sent (FIFO: none overtakes it) |
    | `ge_bad` | `(B, L)` | - | Gilbert-Elliott loss chain: 1 in the bad state |
    | `r_state` | `(B, L, R, 10)` | state | received history (ring buffer; pair-averaged by RSIOP) |
    | `r_send` | `(B, L, R)` | s | its send times |
    | `r_newest` | `(B, L)` | - | ring slot of the newest entry |
    | `r_n` | `(B, L)` | - | valid entries of the ring |
    | `newest_state` | `(B, L, 10)` | state | newest received message (raw) |
    | `newest_send` | `(B, L)` | s | its send time (negative: sent before the start) |
    """

    q_state: np.ndarray = _array(("B", "L", "Q", 10))
    q_send: np.ndarray = _array(("B", "L", "Q"))
    q_arr: np.ndarray = _array(("B", "L", "Q"))
    q_head: np.ndarray = _array(("B", "L"), np.int64)
    q_cnt: np.ndarray = _array(("B", "L"), np.int64)
    last_arr: np.ndarray = _array(("B", "L"), reset=-np.inf)
    ge_bad: np.ndarray = _array(("B", "L"), np.int64)
    r_state: np.ndarray = _array(("B", "L", "R", 10), reset=None)
    r_send: np.ndarray = _array(("B", "L", "R"), reset=None)
    r_newest: np.ndarray = _array(("B", "L"), np.int64, None)
    r_n: np.ndarray = _array(("B", "L"), np.int64, None)
    newest_state: np.ndarray = _array(("B", "L", 10), reset=None)
    newest_send: np.ndarray = _array(("B", "L"), reset=None)


@dataclass
class EstimatorState(_Group):
    """The RSIOP estimator's adaptive state per link and state component (group
    ``estimator``).

    | array | shape | unit | meaning |
    |---|---|---|---|
    | `beta` | `(B, L, 10, P)` | - | AR coefficients of the one-step increments |
    | `qbeta` | `(B, L, 10, P)` | - | their adaptation's auxiliary state |
    | `p_sel` | `(B, L, 10)` | - | AR order in use (Akaike selection; else the order) |
    """

    beta: np.ndarray = _array(("B", "L", 10, "P"), reset=None)
    qbeta: np.ndarray = _array(("B", "L", 10, "P"))
    p_sel: np.ndarray = _array(("B", "L", 10), np.int64, None)


@dataclass
class Outputs(_Group):
    """What the kernel reports of the last step, and the metrics' accumulators (group
    ``outputs``). ``o_lead`` and ``o_off`` are stored in ``mode="direct"`` only, where Python
    controllers read them through :class:`~auv_formation_env.onboard.OnboardView` (0 in the
    other modes: their stores would cost the other modes about 3 % of a step).

    | array | shape | unit | meaning |
    |---|---|---|---|
    | `o_err` | `(B, N, 3)` | m | true formation errors (19) |
    | `o_seen` | `(B, N, 3)` | m | perceived errors (19), from the estimates |
    | `o_fun` | `(B, N, 3, 2)` | m | the metrics' funnel now (upper, lower half-widths) |
    | `o_w1` | `(B, N, 3)` | - | transformed errors `W1` (22) |
    | `o_zeta` | `(B, N, 6)` | m/s, rad/s | zeta (25), then zeta_0 used by the law |
    | `o_est` | `(B, L, 10)` | state | each link's estimate of its sender now |
    | `o_age` | `(B, L)` | s | age of each link's newest message |
    | `o_rel` | `(B, E, 6)` | m, m/s | edge `i <- j`: `y_i - y_hat_j - d_ij`, then minus its rate |
    | `o_cmd` | `(B, N, 3)` | N, N m, N m | the step's command |
    | `o_app` | `(B, N, 3)` | N, N m, N m | what the actuators gave for it |
    | `acc` | `(B, N, N_ACC)` | - | per-AUV metric accumulators (layout `A_*`) |
    | `lacc` | `(B, L, N_LACC)` | - | per-link accumulators (layout `LK_*`) |
    | `facc` | `(B, N_FACC)` | - | per-formation accumulators (layout `FA_*`) |
    | `o_lead` | `(B, 6)` | m, m/s | the leader's point `y_0` and its rate now (direct mode) |
    | `o_off` | `(B, E, 6)` | m, m/s | per edge the offset `d_ij` and its rate (direct mode) |
    """

    o_err: np.ndarray = _array(("B", "N", 3))
    o_seen: np.ndarray = _array(("B", "N", 3))
    o_fun: np.ndarray = _array(("B", "N", 3, 2))
    o_w1: np.ndarray = _array(("B", "N", 3))
    o_zeta: np.ndarray = _array(("B", "N", 6))
    o_est: np.ndarray = _array(("B", "L", 10))
    o_age: np.ndarray = _array(("B", "L"))
    o_rel: np.ndarray = _array(("B", "E", 6))
    o_cmd: np.ndarray = _array(("B", "N", 3))
    o_app: np.ndarray = _array(("B", "N", 3))
    acc: np.ndarray = _array(("B", "N", N_ACC))
    lacc: np.ndarray = _array(("B", "L", N_LACC))
    facc: np.ndarray = _array(("B", N_FACC))
    o_lead: np.ndarray = _array(("B", 6))
    o_off: np.ndarray = _array(("B", "E", 6))


#: The state groups by kernel group name, in the kernel's order.
GROUPS: dict[str, type[_Group]] = {
    "plant": Plant,
    "control": ControlState,
    "links": LinkState,
    "estimator": EstimatorState,
    "outputs": Outputs,
}


@dataclass
class Records:
    """Time series written by :meth:`Simulation.run` at every ``record_every``-th step.

    ``T`` is the number of records, ``L`` the number of AUV-to-AUV links (in the order of the
    graph's edges that are not from the leader).

    Attributes:
        t: record times ``(T,)`` [s].
        state: true states ``(B, T, N, 10)``.
        error: true formation errors (19) ``(B, T, N, 3)`` [m].
        seen: the errors each controller saw (with estimated neighbours) ``(B, T, N, 3)`` [m].
        upper, lower: funnel half-widths ``(B, T, N, 3)`` [m] (the true error should stay in
            ``(-lower, upper)``).
        w1: transformed errors ``W1`` ``(B, T, N, 3)``.
        zeta: virtual control ``zeta`` of eq. (25) ``(B, T, N, 3)`` [m/s, rad/s, rad/s].
        zeta0: the differentiator's output ``zeta_0`` used by the control law ``(B, T, N, 3)``.
        command: commanded inputs ``(B, T, N, 3)`` [N, N m, N m].
        applied: applied inputs after the actuator model ``(B, T, N, 3)``.
        pred_error: estimate minus truth of each link's neighbour ``(B, T, L, 10)``.
        age: age of the newest received sample per link ``(B, T, L)`` [s].
    """

    t: np.ndarray
    state: np.ndarray
    error: np.ndarray
    seen: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    w1: np.ndarray
    zeta: np.ndarray
    zeta0: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    pred_error: np.ndarray
    age: np.ndarray

    @classmethod
    def empty(cls, b: int, t: int, n: int, n_links: int) -> Records:
        """Zero-filled records (``t = 0`` disables recording)."""
        z = np.zeros
        return cls(
            t=z(t),
            state=z((b, t, n, N_STATE)),
            error=z((b, t, n, 3)),
            seen=z((b, t, n, 3)),
            upper=z((b, t, n, 3)),
            lower=z((b, t, n, 3)),
            w1=z((b, t, n, 3)),
            zeta=z((b, t, n, 3)),
            zeta0=z((b, t, n, 3)),
            command=z((b, t, n, 3)),
            applied=z((b, t, n, 3)),
            pred_error=z((b, t, n_links, N_STATE)),
            age=z((b, t, n_links)),
        )
