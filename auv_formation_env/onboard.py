"""What one AUV may know at a control instant: the on-board view a Python controller reads.

A :class:`OnboardView` wraps a :class:`~auv_formation_env.core.Simulation` and shows, for every
formation ``b`` and AUV ``i``, the quantities that AUV can know on board at the current step
``t_k``: its own state and vehicle model, its desired offsets and the leader's point (for the
AUVs the graph pins to the leader), the acoustic messages it has received from each neighbour,
the built-in estimator's estimate of each neighbour, its perceived formation error and its
funnel. It holds **no true state of another AUV**: row ``[b, i]`` of every field is a function
of AUV ``i``'s own state and of the messages delivered to it, nothing else (a test checks
it). ``OnboardView(sim, oracle=True)`` adds the true neighbour states and the true error,
labelled as an oracle.

Neighbours sit in ``K`` slots per AUV (``K`` the largest in-degree of the graph): slot ``k``
of AUV ``i`` is the ``k``-th edge into ``i`` in ``Scenario.graph.edges`` order; ``slot_sender``
names the sender (an AUV index ``0 .. N-1``, :data:`LEADER` for the virtual leader,
:data:`EMPTY` for a padding slot) and ``slot_mask`` marks the used slots. Per-slot fields of
the leader hold its exact reference where it has one (points) and NaN where it has none (it
sends no messages); padding slots hold NaN (0 in ``history_count``).

The arrays are read-only and valid for the current step only: the simulation's buffers change
in place when it advances (copy what you keep). Fields computed from the buffers (slot
gathers, points) are computed on first access in a step and cached until the next one; fields
computed from other fields read those through the cache.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from .dynamics import P_ELL
from .formation import TR_POS, TR_VEL
from .virtual_point import point, point_rate

if TYPE_CHECKING:
    from .core import Simulation

__all__ = ["EMPTY", "LEADER", "FIELDS", "ORACLE_FIELDS", "OnboardView"]

#: ``slot_sender`` of the virtual leader's slot.
LEADER = -1
#: ``slot_sender`` of a padding slot (an AUV with fewer than ``K`` neighbours).
EMPTY = -2


class OnboardView:
    """The on-board view of every AUV of a simulation at its current step (module docstring).

    Shapes: ``B`` formations, ``N`` AUVs, ``K`` neighbour slots per AUV, ``R`` entries of the
    received history per link. States are ``[x, y, z, theta, psi, u, v, w, q, r]`` (m, rad,
    m/s, rad/s); points are virtual control points ``y = H(eta)`` (eq. 3, ``ell`` ahead of the
    centre of mass); the unit "state" is that of a state's entries.

    | field | shape | unit | meaning |
    |---|---|---|---|
    | `time` | `(B,)` | s | the control instant `t_k` of each formation |
    | `step` | `(B,)` | - | its step index `k` (`t_k = k dt`) |
    | `state` | `(B, N, 10)` | state | the AUV's own state `[eta, nu]` |
    | `point` | `(B, N, 3)` | m | its own virtual point `y_i = H(eta_i)` |
    | `point_rate` | `(B, N, 3)` | m/s | its rate `J1* nu* + J2*` (eq. 4) |
    | `error` | `(B, N, 3)` | m | perceived formation error (19) `sum_j (y_i - y_hat_j - d_ij)` |
    | `funnel_upper` | `(B, N, 3)` | m | upper half-width of the scored funnel now |
    | `funnel_lower` | `(B, N, 3)` | m | lower half-width of the scored funnel now |
    | `last_command` | `(B, N, 3)` | N, N m, N m | the command of the step that ended at `t_k` |
    | `last_applied` | `(B, N, 3)` | N, N m, N m | what the actuators gave for it (saturated) |
    | `u_max` | `(B, N, 3)` | N, N m, N m | actuator limits (surge force, pitch and yaw moments) |
    | `alpha` | `(B, N, 3)` | - | actuator gains `alpha` of eq. (9) |
    | `mass` | `(B, N, 5)` | kg, kg m^2 | `m11, m22, m33, m_q, m_r` (with added mass) |
    | `damping_quadratic` | `(B, N, 5)` | kg/m, kg m^2 | `abs(u)`-proportional damping per channel |
    | `damping_linear` | `(B, N, 5)` | kg/s, kg m^2/s | linear damping per channel |
    | `restoring` | `(B, N)` | N m | pitch restoring coefficient `m g GM_L` |
    | `ell` | `(B, N)` | m | distance of the virtual point ahead of the centre of mass |
    | `n_neighbours` | `(B, N)` | - | in-degree `b_i` (the leader counts) |
    | `slot_sender` | `(B, N, K)` | - | sender of each slot: AUV index, `LEADER` or `EMPTY` |
    | `slot_mask` | `(B, N, K)` | - | True for a used slot |
    | `slot_ell` | `(B, N, K)` | m | the sender's `ell` (NaN: leader, padding), for `H(message)` |
    | `offset` | `(B, N, K, 3)` | m | desired offset `d_ij` (the AUV's point minus the sender's) |
    | `offset_rate` | `(B, N, K, 3)` | m/s | its rate |
    | `estimate` | `(B, N, K, 10)` | state | the built-in estimator's estimate of the sender now |
    | `estimate_point` | `(B, N, K, 3)` | m | `H(estimate)`; the leader's exact point in its slot |
    | `estimate_point_rate` | `(B, N, K, 3)` | m/s | its rate; the leader's exact rate on its slot |
    | `message` | `(B, N, K, 10)` | state | newest message received from the sender |
    | `message_time` | `(B, N, K)` | s | its send time (negative: sent before the start) |
    | `message_age` | `(B, N, K)` | s | `time - message_time` |
    | `history` | `(B, N, K, R, 10)` | state | the estimator's received history, newest first |
    | `history_time` | `(B, N, K, R)` | s | send times of the history's entries |
    | `history_count` | `(B, N, K)` | - | valid entries of the history (the rest are NaN) |

    The history is the one the built-in estimator reads: with RSIOP's pair averaging
    (``EstimatorConfig(smooth=True)``) each entry is the mean of two consecutive messages at
    their mean send time, and samples closer than the estimator's ``spacing`` replace the
    newest; ``message`` is always the raw newest message. The scored funnel is the one the
    metrics use (Table 4's, fixed at the start from the initial error's sign).

    With ``oracle=True`` two more fields exist (``view.oracle`` is then True, and runs say so):

    | field | shape | unit | meaning |
    |---|---|---|---|
    | `true_slot_state` | `(B, N, K, 10)` | state | the sender's true state (NaN: leader, pad) |
    | `true_error` | `(B, N, 3)` | m | the true formation error (19), as scored |

    Args:
        sim: the simulation to view, in ``mode="direct"`` (a Python controller's).
        oracle: add the oracle fields.
    """

    def __init__(self, sim: Simulation, oracle: bool = False) -> None:
        if not isinstance(oracle, bool):
            raise ValueError(f"oracle must be True or False, got {oracle!r}")
        if sim.mode != "direct":
            raise ValueError(
                "an OnboardView needs a Simulation in mode='direct' (the mode of Python "
                "controllers, where the kernel stores the references the view shows), got "
                f"mode={sim.mode!r}"
            )
        self._sim = sim
        self.oracle = oracle
        n = sim.n_auv
        #: scenario step [s]
        self.dt = float(sim.dt)
        ptr, order = sim.auv_ptr, sim.auv_edges
        deg = np.diff(ptr)
        #: neighbour slots per AUV
        self.n_slots = int(deg.max()) if deg.size else 0
        k_max = self.n_slots
        slot_edge = np.full((n, k_max), -1, dtype=np.int64)
        for i in range(n):  # set-up only: the slots of the graph's edges, once per view
            slot_edge[i, : deg[i]] = order[ptr[i] : ptr[i + 1]]
        used = slot_edge >= 0
        edge = np.where(used, slot_edge, 0)
        sender = np.where(used, sim.edge_send[edge], EMPTY)  # edge_send: -1 (LEADER) for it
        link = np.where(used, sim.edge_link[edge], -1)
        self._edge = edge  # (N, K) edge of each slot (0 where unused: masked)
        self._used = used
        self._is_link = link >= 0  # (N, K) slots fed by a link (a neighbour AUV)
        self._link = np.where(link >= 0, link, 0)
        self._is_leader = sender == LEADER
        self._sender = np.where(sender >= 0, sender, 0)
        shape = (sim.n_b, n, k_max)
        act, prm = sim.params_view("act"), sim.params_view("prm")  # named fields, no copy
        self._fixed = {
            "slot_sender": _frozen(np.broadcast_to(sender, shape)),
            "slot_mask": _frozen(np.broadcast_to(used, shape)),
            "n_neighbours": _frozen(np.broadcast_to(deg.astype(np.int64), (sim.n_b, n))),
            "state": _frozen(sim.x.view()),
            "error": _frozen(sim.o_seen.view()),
            "funnel_upper": _frozen(sim.o_fun[..., 0]),
            "funnel_lower": _frozen(sim.o_fun[..., 1]),
            "last_command": _frozen(sim.o_cmd.view()),
            "last_applied": _frozen(sim.o_app.view()),
            "u_max": _frozen(act["u_max"]),
            "alpha": _frozen(act["alpha"]),
            "mass": _frozen(prm["mass"]),
            "damping_quadratic": _frozen(prm["quadratic_damping"]),
            "damping_linear": _frozen(prm["linear_damping"]),
            "restoring": _frozen(prm["restoring"]),
            "ell": _frozen(prm["ell"]),
        }
        if oracle:
            self._fixed["true_error"] = _frozen(sim.o_err.view())
        self._cache: dict[str, np.ndarray] = {}
        self._stamp = -1

    # ------------------------------------------------------------------------ plumbing

    def _get(self, name: str, make: Callable[[], np.ndarray]) -> np.ndarray:
        stamp = int(self._sim.step_index.sum())  # changes whenever any formation advances or resets
        if stamp != self._stamp:
            self._cache.clear()
            self._stamp = stamp
        out = self._cache.get(name)
        if out is None:
            out = _frozen(make())
            self._cache[name] = out
        return out

    def refresh(self) -> None:
        """Forget the fields cached for this step (a driver calls it when the simulation was
        reset to the same step count, where the cache key cannot see the change)."""
        self._cache.clear()
        self._stamp = -1

    def _per_slot(self, per_link: np.ndarray, fill: float = np.nan) -> np.ndarray:
        """``(B, L, ...)`` per-link values into ``(B, N, K, ...)`` slots (``fill`` elsewhere)."""
        out = per_link[:, self._link]
        mask = self._is_link.reshape(self._is_link.shape + (1,) * (out.ndim - 3))
        return np.where(mask, out, fill)

    def __getattr__(self, name: str) -> np.ndarray:
        fixed = self.__dict__.get("_fixed")
        if fixed is not None and name in fixed:
            return fixed[name]
        if name in _COMPUTED and (self.__dict__.get("oracle") or name not in _ORACLE_ONLY):
            return self._get(name, lambda: _COMPUTED[name](self))
        if name in _ORACLE_ONLY:
            raise AttributeError(
                f"'{name}' is an oracle field: it exists only in OnboardView(sim, oracle=True)"
            )
        raise AttributeError(
            f"OnboardView has no field {name!r}; the fields are: {', '.join(FIELDS)}"
        )

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.fields()))

    def fields(self) -> tuple[str, ...]:
        """The names of this view's fields (the oracle's included when it has them)."""
        return FIELDS + (ORACLE_FIELDS if self.oracle else ())

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field by name (computes the lazy ones)."""
        return {name: getattr(self, name) for name in self.fields()}


# ---------------------------------------------------------------------- computed fields


def _time(v: OnboardView) -> np.ndarray:
    return v._sim.step_index * v._sim.dt


def _step(v: OnboardView) -> np.ndarray:
    return v._sim.step_index.copy()


def _point(v: OnboardView) -> np.ndarray:
    s = v._sim
    return point(s.x[..., :5], s.prm[..., P_ELL])


def _point_rate(v: OnboardView) -> np.ndarray:
    s = v._sim
    return point_rate(s.x, s.prm[..., P_ELL])


def _offset(v: OnboardView) -> np.ndarray:
    out = v._sim.o_off[:, v._edge, TR_POS : TR_POS + 3]
    return np.where(v._used[..., None], out, np.nan)


def _offset_rate(v: OnboardView) -> np.ndarray:
    out = v._sim.o_off[:, v._edge, TR_VEL : TR_VEL + 3]
    return np.where(v._used[..., None], out, np.nan)


def _estimate(v: OnboardView) -> np.ndarray:
    return v._per_slot(v._sim.o_est)


def _sender_ell(v: OnboardView) -> np.ndarray:
    """``(B, N, K)`` the senders' ``ell`` (a constant of each vehicle, known to all)."""
    return np.where(v._is_link, v._sim.prm[:, v._sender, P_ELL], np.nan)


def _leader_on_slots(v: OnboardView, per_link: np.ndarray, c0: int) -> np.ndarray:
    lead = v._sim.o_lead[:, None, None, c0 : c0 + 3]
    return np.where(v._is_leader[..., None], lead, per_link)


def _estimate_point(v: OnboardView) -> np.ndarray:
    return _leader_on_slots(v, point(v.estimate[..., :5], v.slot_ell), TR_POS)


def _estimate_point_rate(v: OnboardView) -> np.ndarray:
    return _leader_on_slots(v, point_rate(v.estimate, v.slot_ell), TR_VEL)


def _message(v: OnboardView) -> np.ndarray:
    return v._per_slot(v._sim.newest_state)


def _message_time(v: OnboardView) -> np.ndarray:
    return v._per_slot(v._sim.newest_send)


def _message_age(v: OnboardView) -> np.ndarray:
    return v.time[:, None, None] - v.message_time


def _history_index(v: OnboardView) -> tuple[np.ndarray, np.ndarray]:
    """Ring positions ``(B, L, R)`` of each link's history, newest first, and their validity."""
    s = v._sim
    r = s.r_send.shape[2]
    back = np.arange(r)
    pos = (s.r_newest[:, :, None] - back) % r
    return pos, back < s.r_n[:, :, None]


def _history(v: OnboardView) -> np.ndarray:
    s = v._sim
    pos, ok = _history_index(v)
    hist = np.take_along_axis(s.r_state, pos[..., None], axis=2)
    return v._per_slot(np.where(ok[..., None], hist, np.nan))


def _history_time(v: OnboardView) -> np.ndarray:
    s = v._sim
    pos, ok = _history_index(v)
    return v._per_slot(np.where(ok, np.take_along_axis(s.r_send, pos, axis=2), np.nan))


def _history_count(v: OnboardView) -> np.ndarray:
    return np.where(v._is_link, v._sim.r_n[:, v._link], 0)


def _true_slot_state(v: OnboardView) -> np.ndarray:
    s = v._sim
    true = s.x[:, v._sender]
    return np.where(v._is_link[..., None], true, np.nan)


_COMPUTED: dict[str, Callable[[OnboardView], np.ndarray]] = {
    "time": _time,
    "step": _step,
    "point": _point,
    "point_rate": _point_rate,
    "offset": _offset,
    "offset_rate": _offset_rate,
    "estimate": _estimate,
    "estimate_point": _estimate_point,
    "estimate_point_rate": _estimate_point_rate,
    "slot_ell": _sender_ell,
    "message": _message,
    "message_time": _message_time,
    "message_age": _message_age,
    "history": _history,
    "history_time": _history_time,
    "history_count": _history_count,
    "true_slot_state": _true_slot_state,
}
_ORACLE_ONLY = frozenset({"true_slot_state", "true_error"})

#: The view's fields, in the documented table's order.
FIELDS: tuple[str, ...] = (
    "time", "step", "state", "point", "point_rate", "error", "funnel_upper", "funnel_lower",
    "last_command", "last_applied", "u_max", "alpha", "mass", "damping_quadratic",
    "damping_linear", "restoring", "ell", "n_neighbours", "slot_sender", "slot_mask", "slot_ell",
    "offset", "offset_rate", "estimate", "estimate_point", "estimate_point_rate", "message",
    "message_time", "message_age", "history", "history_time", "history_count",
)  # fmt: skip
#: The fields ``oracle=True`` adds.
ORACLE_FIELDS: tuple[str, ...] = ("true_slot_state", "true_error")


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` as a read-only array (a view when ``a`` is one)."""
    a = a.view() if isinstance(a, np.ndarray) else np.asarray(a)
    a.flags.writeable = False
    return a
