"""Formation controllers: prescribed performance control (PPC, eqs. 19-28) and backstepping.

Both follow the sign-consistent reading of docs/model.md (prescribed performance control). For
AUV ``i`` with neighbours ``j`` (``b_i`` of them, ``a_ij = 1``), virtual point ``y_i = H(eta_i)``
and estimates ``y_hat_j``:

.. math::

    e_i = \\sum_j (y_i - \\hat y_j - d_{ij})                                   \\quad (19)

    \\bar\\Gamma(t) = (\\bar\\Gamma_0 - \\Gamma_\\infty) e^{-s t} + \\Gamma_\\infty   \\quad (21)

    W_1 = \\frac{\\bar\\Gamma \\underline\\Gamma e}{(\\bar\\Gamma - e)(\\underline\\Gamma + e)},
    \\quad \\dot W_1 = P \\dot e + Q                                                \\quad (22)-(23)

    \\zeta = J_1^{*-1} \\Big( \\big(P^{-1}(-K_1 W_1 - Q) + \\sum_j (\\dot{\\hat y}_j
    + \\dot d_{ij})\\big) / b_i - J_2^* \\Big)                                     \\quad (25)

    u = \\alpha^{-1} \\big( -K_2 W_2 - b_i J_1^{*T} P W_1 + C^* \\nu^* + D^* \\nu^* + g^*
    + M^* \\dot\\zeta_0 \\big), \\quad W_2 = \\nu^* - \\zeta_0      \\quad (27)-(28)

with Levant's differentiator (26) giving ``zeta_0`` and ``zeta_0_dot``. With true neighbour
states, no disturbance and no saturation this gives
``V_dot = -W1^T K1 W1 - W2^T K2 W2`` for ``V = 1/2 (W1^T W1 + W2^T M* W2)`` (up to the
differentiator's error). Backstepping is the same structure with ``W1 = e``, ``P = I``, ``Q = 0``.

The funnel's initial width is 5.1 m on the side of the initial error's sign and 1.1 m on the other
(Table 4), per axis and AUV, fixed at the first control step. A perceived error outside the funnel
(possible with estimated neighbours) is clamped to ``(1 - clamp)`` of the bound before the
mapping, so that ``W1`` stays finite; metrics always use the true error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np

from .actuators import ACT_UMAX
from .checks import is_count, is_positive, is_real, is_tuple_of
from .dynamics import (
    IX_Q,
    IX_R,
    IX_THETA,
    IX_U,
    IX_V,
    IX_W,
    P_DL,
    P_DQ,
    P_ELL,
    P_M,
    P_WGM,
    actuated_terms,
)
from .layout import PackedRow

__all__ = [
    "ControllerConfig",
    "CTL_ROW",
    "Guards",
    "KINDS",
    "funnel",
    "funnel_bound",
    "mapping",
    "mapping_pq",
    "pitch_envelope",
    "pitch_protection",
    "funnel_recovery",
    "recovered_decay",
    "guarded_funnel",
    "antiwindup_step",
    "saturation_excess",
    "antiwindup_coefficients",
    "antiwindup",
]

#: Controller names and their kernel codes.
KINDS = {"none": 0, "ppc": 1, "backstepping": 2}
CK_NONE, CK_PPC, CK_BACKSTEPPING = KINDS["none"], KINDS["ppc"], KINDS["backstepping"]

#: Packed :class:`ControllerConfig` ``Simulation.ctl (N_CTL,)`` (:meth:`ControllerConfig.to_array`;
#: the attributes of the same names document each field); axes x, y, z, channels T1, T4, T5.
CTL_ROW = PackedRow(
    "ctl",
    [
        ("kind", 1, "code", "controller (KINDS)"),
        ("k1", 3, "1/s", "outer gains K1 for the x, y, z errors"),
        ("k2", 3, "kg/s, kg m^2/s", "inner gains K2 for u, q, r"),
        ("g0_large", 1, "m", "funnel half-width at t = 0 on the initial error's side"),
        ("g0_small", 1, "m", "funnel half-width at t = 0 on the other side"),
        ("g_inf", 1, "m", "final funnel half-width"),
        ("decay", 1, "1/s", "funnel decay rate"),
        ("s0", 1, "-", "Levant differentiator gain (26)"),
        ("s1", 1, "-", "Levant differentiator gain (26)"),
        ("clamp", 1, "-", "relative margin keeping a perceived error inside its funnel"),
        ("funnel_start", 1, "code", "when the funnel starts to shrink (FUNNEL_STARTS)"),
        ("startup", 1, "code", "start-up behaviour (STARTUPS)"),
        ("diff_substeps", 1, "-", "differentiator substeps per control step"),
        ("zeta_limit", 3, "m/s, rad/s, rad/s", "bounds on the virtual control (25); 0 = off"),
        ("guarded", 1, "flag", "the guards are on (1) or the paper's law (0)"),
        ("theta_max", 1, "rad", "guards: pitch envelope (0 = off)"),
        ("pitch_gain", 1, "1/s", "guards: pitch-envelope rate k_theta"),
        ("recovery", 1, "flag", "guards: funnel recovery"),
        ("recovery_margin", 1, "-", "guards: recovery trigger margin"),
        ("recovery_width", 1, "-", "guards: error at 1 / width of the new bound"),
        ("antiwindup", 1, "flag", "guards: funnel widening while saturated"),
        ("antiwindup_gain", 1, "m/s", "guards: widening per unit of relative saturation"),
        ("antiwindup_decay", 1, "1/s", "guards: decay rate of the widening"),
    ],
)
C_KIND = CTL_ROW.offset("kind")
C_K1 = CTL_ROW.offset("k1")  # 3 values
C_K2 = CTL_ROW.offset("k2")  # 3 values
C_G0L = CTL_ROW.offset("g0_large")
C_G0S = CTL_ROW.offset("g0_small")
C_GINF = CTL_ROW.offset("g_inf")
C_DECAY = CTL_ROW.offset("decay")
C_S0 = CTL_ROW.offset("s0")
C_S1 = CTL_ROW.offset("s1")
C_CLAMP = CTL_ROW.offset("clamp")
C_START = CTL_ROW.offset("funnel_start")
C_HOLD = CTL_ROW.offset("startup")
C_NSUB = CTL_ROW.offset("diff_substeps")
C_ZLIM = CTL_ROW.offset("zeta_limit")  # 3 values; 0 = off
# guards (ControllerConfig.guards; all 0 = the paper's controller): the row's last fields
C_GUARD = CTL_ROW.offset("guarded")
C_THMAX = CTL_ROW.offset("theta_max")
C_KTH = CTL_ROW.offset("pitch_gain")
C_REC = CTL_ROW.offset("recovery")
C_RMARGIN = CTL_ROW.offset("recovery_margin")
C_RWIDTH = CTL_ROW.offset("recovery_width")
C_AW = CTL_ROW.offset("antiwindup")
C_AWGAIN = CTL_ROW.offset("antiwindup_gain")
C_AWDECAY = CTL_ROW.offset("antiwindup_decay")
N_CTL = CTL_ROW.width
N_GUARD = N_CTL - C_GUARD
#: The packed fields of the guards (:meth:`Guards.packed`).
GUARD_FIELDS = CTL_ROW.names[CTL_ROW.names.index("guarded") :]

#: When the funnel starts to shrink, and the kernel codes.
FUNNEL_STARTS = {"zero": 0, "first_message": 1}
FS_ZERO, FS_FIRST_MESSAGE = FUNNEL_STARTS["zero"], FUNNEL_STARTS["first_message"]
#: Start-up behaviours, and the kernel codes.
STARTUPS = {"act": 0, "hold": 1}
SU_ACT, SU_HOLD = STARTUPS["act"], STARTUPS["hold"]

#: The two sides of a funnel in ``(..., 2)`` arrays (``g0``, ``Simulation.o_fun``): upper, lower.
UP, LO = 0, 1
#: Layout of a controller's per-AUV outputs ``info (N, N_INFO)``: W1, the funnel's upper and lower
#: half-widths, zeta (25), zeta_0 used (3 values each).
INFO_W1, INFO_UP, INFO_LO, INFO_ZETA, INFO_ZETA0 = 0, 3, 6, 9, 12
#: ... and the number of funnel recoveries of the step (guards).
INFO_REC = 15
N_INFO = 16


def _triple(v: Sequence[float] | float, name: str) -> tuple[float, float, float]:
    vals = (v,) * 3 if is_real(v) else v
    if not is_tuple_of(vals, 3, is_positive):
        raise ValueError(f"controller '{name}' must be 3 finite gains > 0, got {v!r}")
    return tuple(float(x) for x in vals)  # type: ignore[return-value,union-attr]


@dataclass(frozen=True)
class Guards:
    """The guards of the ``ppc-guarded`` reference: what PPC designs for real vehicles add to the
    paper's law (each can be switched off; ``ControllerConfig(guards=None)`` is the paper's).

    Attributes:
        theta_max: pitch envelope [rad] (:func:`pitch_envelope`); ``None`` switches it off.
            Default 45 deg, a typical AUV autopilot limit.
        pitch_gain: rate ``k_theta`` [1/s] at which the pitch-rate demand may drive the pitch
            towards the envelope's edge.
        recovery: re-initialise a funnel that a perceived error leaves (:func:`funnel_recovery`).
        recovery_margin: the error triggers a recovery when it passes ``1 - margin`` of its
            bound, in (0, 0.5).
        recovery_width: after a recovery the error sits at ``1 / width`` of its new bound, > 1 /
            (1 - margin).
        antiwindup: widen the funnel while the actuators saturate (:func:`antiwindup_step`).
        antiwindup_gain: growth of the widening per unit of relative saturation [m/s].
        antiwindup_decay: decay rate of the widening when nothing saturates [1/s].
    """

    theta_max: float | None = math.radians(45.0)
    pitch_gain: float = 0.5
    recovery: bool = True
    recovery_margin: float = 0.1
    recovery_width: float = 2.0
    antiwindup: bool = True
    antiwindup_gain: float = 1.0
    antiwindup_decay: float = 0.5

    def __post_init__(self) -> None:
        if self.theta_max is not None and not (
            is_positive(self.theta_max) and self.theta_max < 0.5 * math.pi
        ):
            raise ValueError(
                f"guards 'theta_max' must be in (0, pi/2) [rad] or None, got {self.theta_max!r}"
            )
        for name in ("pitch_gain", "antiwindup_gain", "antiwindup_decay"):
            if not is_positive(getattr(self, name)):
                raise ValueError(
                    f"guards '{name}' must be a finite number > 0, got {getattr(self, name)!r}"
                )
        for name in ("recovery", "antiwindup"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"guards '{name}' must be True or False")
        m = self.recovery_margin
        if not (is_positive(m) and m < 0.5):
            raise ValueError(f"guards 'recovery_margin' must be in (0, 0.5), got {m!r}")
        w = self.recovery_width
        if not (is_positive(w) and w > 1.0 / (1.0 - m)):
            raise ValueError(
                f"guards 'recovery_width' must be > 1 / (1 - recovery_margin) = "
                f"{1.0 / (1.0 - m):.4g}, got {w!r}"
            )

    def packed(self) -> dict[str, float]:
        """The guards' fields of :data:`CTL_ROW` (``guarded`` ... ``antiwindup_decay``)."""
        return {
            "guarded": 1.0,
            "theta_max": 0.0 if self.theta_max is None else float(self.theta_max),
            "pitch_gain": self.pitch_gain,
            "recovery": 1.0 if self.recovery else 0.0,
            "recovery_margin": self.recovery_margin,
            "recovery_width": self.recovery_width,
            "antiwindup": 1.0 if self.antiwindup else 0.0,
            "antiwindup_gain": self.antiwindup_gain,
            "antiwindup_decay": self.antiwindup_decay,
        }


@dataclass(frozen=True)
class ControllerConfig:
    """Reference controller settings (Table 4 by default).

    Attributes:
        kind: ``"ppc"`` (the paper's), ``"backstepping"`` or ``"none"`` (zero command).
        k1: outer gains ``K1`` for the ``x, y, z`` errors [1/s].
        k2: inner gains ``K2`` for ``u, q, r`` [kg/s, kg m^2/s, kg m^2/s].
        g0_large: funnel half-width at ``t = 0`` on the side of the initial error's sign [m].
        g0_small: funnel half-width at ``t = 0`` on the other side [m].
        g_inf: final funnel half-width [m], ``<= g0_small``.
        decay: funnel decay rate ``s`` [1/s] (not given by the paper), > 0.
        s0, s1: Levant differentiator gains (eq. 26).
        diff_substeps: Euler substeps of the differentiator per control step, >= 1.
        zeta_limit: optional bounds on the virtual control (25), ``(|u_d| [m/s], |q_d| [rad/s],
            |r_d| [rad/s])``; ``None`` (the paper) leaves it free. With long chains of delayed
            neighbours, an unbounded pitch-rate demand can drive a vehicle over 90 deg pitch.
        clamp: relative margin that keeps a perceived error inside the funnel, in (0, 0.5).
        funnel_start: ``"zero"``: the funnel shrinks from ``t = 0``; ``"first_message"``: it
            holds its initial width until the AUV has heard from every neighbour since the start
            (a message sent at ``t >= 0``), then shrinks: before that, the AUV's picture of its
            neighbours is the pre-start history, and prescribing a shrinking error on it forces
            the AUV to act on stale information (docs/model.md, pitfalls of an independent model).
        startup: ``"hold"``: until the AUV has heard from every neighbour since the start, its
            error feedback (the ``K1 W1`` and ``b J1*^T P W1`` terms) is off, so it holds its
            pose against the pre-start picture instead of chasing it; ``"act"``: feedback from
            ``t = 0`` (the paper's text, which is silent on start-up).
    """

    kind: str = "ppc"
    k1: tuple[float, float, float] = (0.2, 0.1, 0.1)
    k2: tuple[float, float, float] = (200.0, 200.0, 400.0)
    g0_large: float = 5.1
    g0_small: float = 1.1
    g_inf: float = 0.1
    decay: float = 0.05
    s0: float = 1.0
    s1: float = 0.1
    diff_substeps: int = 10
    zeta_limit: tuple[float, float, float] | None = None
    clamp: float = 0.05
    funnel_start: str = "zero"
    startup: str = "act"
    guards: Guards | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"controller 'kind' must be one of {sorted(KINDS)}, got {self.kind!r}")
        object.__setattr__(self, "k1", _triple(self.k1, "k1"))
        object.__setattr__(self, "k2", _triple(self.k2, "k2"))
        for name in ("g0_large", "g0_small", "g_inf", "decay", "s0", "s1"):
            v = getattr(self, name)
            if not is_positive(v):
                raise ValueError(f"controller '{name}' must be a finite number > 0, got {v!r}")
        if not self.g_inf <= self.g0_small <= self.g0_large:
            raise ValueError(
                "controller funnel: need g_inf <= g0_small <= g0_large, got "
                f"{self.g_inf}, {self.g0_small}, {self.g0_large}"
            )
        if self.funnel_start not in FUNNEL_STARTS:
            raise ValueError(
                f"controller 'funnel_start' must be one of {sorted(FUNNEL_STARTS)}, "
                f"got {self.funnel_start!r}"
            )
        if self.startup not in STARTUPS:
            raise ValueError(
                f"controller 'startup' must be one of {sorted(STARTUPS)}, got {self.startup!r}"
            )
        if not is_count(self.diff_substeps):
            raise ValueError(
                f"controller 'diff_substeps' must be an integer >= 1, got {self.diff_substeps!r}"
            )
        if self.zeta_limit is not None:
            object.__setattr__(self, "zeta_limit", _triple(self.zeta_limit, "zeta_limit"))
        if not (is_positive(self.clamp) and self.clamp < 0.5):
            raise ValueError(f"controller 'clamp' must be in (0, 0.5), got {self.clamp!r}")
        if self.guards is not None and not isinstance(self.guards, Guards):
            raise ValueError(
                f"controller 'guards' must be a Guards or None, got {type(self.guards).__name__}"
            )
        if self.guards is not None and self.kind != "ppc":
            raise ValueError("controller 'guards' apply to kind='ppc' only")

    def to_array(self) -> np.ndarray:
        """Packed parameters ``(N_CTL,)`` for the kernels (:data:`CTL_ROW`)."""
        off = dict.fromkeys(GUARD_FIELDS, 0.0)
        return CTL_ROW.pack(
            {
                "kind": KINDS[self.kind],
                "k1": self.k1,
                "k2": self.k2,
                "g0_large": self.g0_large,
                "g0_small": self.g0_small,
                "g_inf": self.g_inf,
                "decay": self.decay,
                "s0": self.s0,
                "s1": self.s1,
                "clamp": self.clamp,
                "funnel_start": FUNNEL_STARTS[self.funnel_start],
                "startup": STARTUPS[self.startup],
                "diff_substeps": self.diff_substeps,
                "zeta_limit": (0.0, 0.0, 0.0) if self.zeta_limit is None else self.zeta_limit,
                **(off if self.guards is None else self.guards.packed()),
            }
        )

    def to_dict(self) -> dict:
        """Plain dict (for JSON reports)."""
        d = asdict(self)
        d["k1"], d["k2"] = list(self.k1), list(self.k2)
        if self.zeta_limit is not None:
            d["zeta_limit"] = list(self.zeta_limit)
        return d

    @classmethod
    def guarded(cls, **kw) -> ControllerConfig:
        """The ``ppc-guarded`` reference: the paper's PPC with the default :class:`Guards`
        (``kw`` overrides any field, e.g. ``guards=Guards(recovery=False)``)."""
        return cls(**{"kind": "ppc", "guards": Guards(), **kw})


def _eq21(g0, g_inf, decay, ex):
    """Eq. (21) and its rate from ``ex = exp(-decay t)``: ``((g0 - g_inf) ex + g_inf,
    -decay (g0 - g_inf) ex)``. Plain arithmetic, the one implementation of (21): :func:`funnel`
    runs it on numpy arrays, the kernels compile it (:func:`funnel_bound`)."""
    return (g0 - g_inf) * ex + g_inf, -decay * (g0 - g_inf) * ex


#: Compiled eq. (21) on scalars: ``(half-width, rate) = funnel_bound(g0, g_inf, decay, ex)``.
funnel_bound = nb.njit(cache=True, inline="always")(_eq21)


def funnel(
    t: float | np.ndarray, g0: float | np.ndarray, g_inf: float, decay: float
) -> tuple[np.ndarray, np.ndarray]:
    """Funnel half-width (21) and its rate at ``t`` [s]: ``(g0 - g_inf) exp(-s t) + g_inf``."""
    ex = np.exp(-decay * np.asarray(t, dtype=float))
    return _eq21(np.asarray(g0, dtype=float), g_inf, decay, ex)


def mapping(e: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """Eq. (22): ``W1 = U L e / ((U - e)(L + e))`` for ``-L < e < U`` (elementwise)."""
    e, upper, lower = (np.asarray(a, dtype=float) for a in (e, upper, lower))
    return upper * lower * e / ((upper - e) * (lower + e))


def mapping_pq(
    e: np.ndarray,
    upper: np.ndarray,
    lower: np.ndarray,
    upper_rate: np.ndarray,
    lower_rate: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``P`` and ``Q`` of eq. (23), exactly as printed under it (elementwise)."""
    e, u, lo, du, dl = (
        np.asarray(a, dtype=float) for a in (e, upper, lower, upper_rate, lower_rate)
    )
    den = ((u - e) * (lo + e)) ** 2
    p = (u**2 * lo**2 + u * lo * e**2) / den
    q = (-(lo * du + dl * u) * e**3 - (lo**2 * du - u**2 * dl) * e**2) / den
    return p, q


@nb.njit(cache=True, inline="always")
def funnel_sides(ctl: np.ndarray, e: np.ndarray, r: int, g0: np.ndarray, b: int, i: int) -> None:
    """Table 4: initial half-widths ``g0[b, i] (3, 2)`` (upper, lower) of ``g0 (B, N, 3, 2)``,
    ``g0_large`` on the side of the sign of the initial error ``e[r] (3,)`` (row ``r`` of
    ``e``) and ``g0_small`` on the other."""
    for c in range(3):
        if e[r, c] > 0.0:
            g0[b, i, c, UP] = ctl[C_G0L]
            g0[b, i, c, LO] = ctl[C_G0S]
        else:
            g0[b, i, c, UP] = ctl[C_G0S]
            g0[b, i, c, LO] = ctl[C_G0L]


@nb.njit(cache=True, inline="always")
def funnel_time(
    ctl: np.ndarray,
    oracle: bool,
    fresh: np.ndarray,
    b: int,
    i: int,
    t: float,
    auv_ptr: np.ndarray,
    auv_edges: np.ndarray,
    edge_link: np.ndarray,
    r_send: np.ndarray,
    r_newest: np.ndarray,
) -> float:
    """The funnel clock of AUV ``i`` of formation ``b`` at ``t`` [s]: ``t`` (``funnel_start =
    "zero"``), else the time since it has heard from every neighbour since the start
    (``fresh (B, N)``, -1 until then, updated here; an ``oracle`` knows the truth from the
    start), 0 before. Its links are ``edge_link[auv_edges[auv_ptr[i]:auv_ptr[i + 1]]]``
    (-1 for the leader); the newest received sample's send time ``r_send[b, lk,
    r_newest[b, lk]]`` is negative until a post-start message arrives."""
    if fresh[b, i] < 0.0:
        heard = True
        if oracle:
            fresh[b, i] = 0.0
        for q in range(auv_ptr[i], auv_ptr[i + 1]):
            lk = edge_link[auv_edges[q]]
            if lk >= 0 and r_send[b, lk, r_newest[b, lk]] < 0.0:
                heard = False
        if heard:
            fresh[b, i] = t
    if ctl[C_START] == FS_ZERO:
        return t
    if fresh[b, i] >= 0.0:
        return t - fresh[b, i]
    return 0.0


@nb.njit(cache=True, inline="always")
def feedback_gate(ctl: np.ndarray, fresh: np.ndarray, b: int, i: int) -> float:
    """The error-feedback gate of AUV ``i``: 0 while a ``"hold"`` start-up waits for its first
    messages (``fresh[b, i] < 0``, see :func:`funnel_time`), else 1."""
    return 0.0 if ctl[C_HOLD] == SU_HOLD and fresh[b, i] < 0.0 else 1.0


@nb.njit(cache=True, inline="always")
def _levant_substep(
    z0: float, z1: float, target: float, s0: float, s1: float, h: float
) -> tuple[float, float, float]:
    """One explicit Euler substep ``h`` [s] of Levant's differentiator (26) of ``target``:
    returns the new ``(z0, z1)`` and the rate ``z0_dot`` used."""
    diff = z0 - target
    sg = 1.0 if diff > 0.0 else (-1.0 if diff < 0.0 else 0.0)
    rate = -s0 * math.sqrt(abs(diff)) * sg + z1
    # sign(zeta1 - zeta0_dot) = sign(zeta0 - zeta)
    return z0 + h * rate, z1 - h * s1 * sg, rate


@nb.njit(cache=True, inline="always")
def pitch_envelope(q_d: float, theta: float, theta_max: float, gain: float) -> float:
    """Pitch envelope: the pitch-rate demand ``q_d`` [rad/s] limited to
    ``[-k (theta_max + theta), k (theta_max - theta)]``, ``k = gain`` [1/s].

    In the 5-DOF model ``theta_dot = q``; while ``q`` follows ``q_d`` the barriers
    ``h = theta_max -+ theta`` obey ``h_dot >= -k h``, so ``|theta| <= theta_max`` is invariant
    (a first-order control barrier function, Ames et al., IEEE TAC 2017, with a linear class-K
    function). Outside the envelope the demand drives the pitch back. A real autopilot's pitch
    limit does the same job; the inner loop's lag lets ``theta`` pass ``theta_max`` slightly."""
    hi = gain * (theta_max - theta)
    lo = -gain * (theta_max + theta)
    return min(max(q_d, lo), hi)


@nb.njit(cache=True, inline="always")
def pitch_protection(
    u_q: float,
    theta: float,
    q: float,
    theta_max: float,
    gain: float,
    k2q: float,
    m_q: float,
    h_q: float,
    alpha_q: float,
) -> float:
    """Envelope protection of the pitch moment: the command ``u_q`` [N m] kept between the
    moments that would drive ``q`` [rad/s] onto the envelope's rate bounds
    ``q_hi = k (theta_max - theta)`` and ``q_lo = -k (theta_max + theta)`` (``k = gain``).

    With the pitch dynamics ``m_q q_dot = alpha_q u_q - h_q`` (``h_q`` the Coriolis, damping and
    restoring moments), ``u_hi = (m_q q_hi_dot - k2q (q - q_hi) + h_q) / alpha_q`` gives
    ``m_q (q - q_hi)_dot = -k2q (q - q_hi)``, so ``q`` settles below ``q_hi`` and then
    ``theta_dot = q <= k (theta_max - theta)`` keeps ``theta <= theta_max``; the same on the
    lower side. ``u_lo < u_hi`` always (their difference is ``2 k2q k theta_max / alpha_q``), so
    the command is clipped into ``[u_lo, u_hi]``: it is the paper's whenever that keeps the pitch
    inside the envelope, as in the envelope protection of flight control laws. It is needed
    beside :func:`pitch_envelope` because the law's cross term ``b_i J1*^T P W1`` uses the pitch
    to move the virtual point and can outweigh the pitch-rate tracking."""
    q_hi = gain * (theta_max - theta)
    q_lo = -gain * (theta_max + theta)
    dq = -gain * q  # q_hi_dot = q_lo_dot
    u_hi = (m_q * dq - k2q * (q - q_hi) + h_q) / alpha_q
    u_lo = (m_q * dq - k2q * (q - q_lo) + h_q) / alpha_q
    return min(max(u_q, u_lo), u_hi)


@nb.njit(cache=True, inline="always")
def funnel_recovery(
    e: float, up: float, lo: float, margin: float, width: float
) -> tuple[bool, float, float]:
    """Funnel recovery for one channel: when the perceived error ``e`` [m] passes ``1 - margin``
    of its bound (``up`` above, ``lo`` below: the funnel is ``(-lo, up)``), the bound on its side
    is re-initialised to ``width |e|`` (the error sits at ``1 / width`` of it) and the other side
    keeps its current value; the caller restarts the decay (21) from there.

    Returns ``(recovered, new_up, new_lo)``. Without it, an error outside the funnel is clamped
    and ``W1`` pins at its largest value, the commands go bang-bang and a vehicle can pitch over.
    Re-initialising the performance function after a violation is the usual remedy in the
    prescribed-performance literature for constraints that estimates or faults break."""
    if e > (1.0 - margin) * up:
        return True, width * e, lo
    if e < -(1.0 - margin) * lo:
        return True, up, -width * e
    return False, up, lo


@nb.njit(cache=True, inline="always")
def recovered_decay(
    ctl: np.ndarray, recovered_at: np.ndarray, b: int, i: int, c: int, ex: float, tf: float
) -> float:
    """The decay factor of (21) for channel ``c`` of AUV ``i`` under the guards: ``ex =
    exp(-decay tf)`` until the channel's first recovery, then ``exp(-decay (tf -
    recovered_at))`` with ``recovered_at (B, N, 3)`` the funnel time [s] of its last recovery
    (:func:`guarded_funnel`)."""
    if recovered_at[b, i, c] != 0.0:
        return math.exp(-ctl[C_DECAY] * (tf - recovered_at[b, i, c]))
    return ex


@nb.njit(cache=True, inline="always")
def guarded_funnel(
    ctl: np.ndarray,
    g0: np.ndarray,
    recovered_at: np.ndarray,
    b: int,
    i: int,
    c: int,
    e: float,
    up: float,
    lo: float,
    dup: float,
    dlo: float,
    widen: float,
    tf: float,
    info: np.ndarray,
) -> tuple[float, float, float, float]:
    """The guards' funnel of channel ``c`` of AUV ``i`` at funnel time ``tf`` [s]: the bounds
    ``up, lo`` of (21) (and their rates ``dup, dlo``) widened by the anti-windup ``widen`` [m]
    (:func:`antiwindup_step`), then, with recovery on, :func:`funnel_recovery` for the
    perceived error ``e`` [m]: a recovered side's initial half-width ``g0 (B, N, 3, 2)``
    restarts from the new bound (at least ``g_inf``), ``recovered_at[b, i, c] = tf`` restarts the
    decay and ``info[i, INFO_REC]`` counts it. Returns ``(up, lo, dup, dlo)``."""
    up += widen
    lo += widen
    if ctl[C_REC] == 1.0:
        hit, n_up, n_lo = funnel_recovery(e, up, lo, ctl[C_RMARGIN], ctl[C_RWIDTH])
        if hit:
            ginf, s = ctl[C_GINF], ctl[C_DECAY]
            g0[b, i, c, UP] = max(n_up - widen, ginf)
            g0[b, i, c, LO] = max(n_lo - widen, ginf)
            recovered_at[b, i, c] = tf
            up = g0[b, i, c, UP] + widen
            lo = g0[b, i, c, LO] + widen
            dup = -s * (g0[b, i, c, UP] - ginf)
            dlo = -s * (g0[b, i, c, LO] - ginf)
            info[i, INFO_REC] += 1.0
    return up, lo, dup, dlo


@nb.njit(cache=True, inline="always")
def antiwindup_step(lam: float, sat: float, gain: float, decay: float, ed: float) -> float:
    """One step of the anti-windup widening ``lam`` [m] of an AUV's funnel:
    ``lam_dot = -decay lam + gain sat``, exact over a step with ``sat`` held (``ed =
    exp(-decay dt)``). ``sat`` >= 0 is the relative saturation of the step
    (:func:`saturation_excess`), so ``lam`` grows only while an actuator saturates and decays
    otherwise. The widened funnel keeps ``W1`` from demanding what the actuators cannot give, in
    the spirit of the auxiliary systems for input saturation (Chen, Ge and Ren, Automatica 2011)
    applied to the performance bounds instead of the tracking error."""
    return lam * ed + gain * sat * (1.0 - ed) / decay


@nb.njit(cache=True, inline="always")
def saturation_excess(cmd: np.ndarray, applied: np.ndarray, act: np.ndarray, b: int, i: int):
    """Relative saturation of AUV ``i``: ``max_c |cmd_c - applied_c| / u_max_c`` (0 when the
    actuators give what was commanded); ``cmd, applied (3,)`` [N, N m], ``act (B, N, 10)`` the
    packed actuator parameters (``u_max`` first)."""
    m = 0.0
    for c in range(3):
        m = max(m, abs(cmd[c] - applied[c]) / act[b, i, ACT_UMAX + c])
    return m


@nb.njit(cache=True, inline="always")
def antiwindup_coefficients(ctl: np.ndarray, dt: float) -> tuple[bool, float]:
    """Whether the guards' anti-windup is on for the packed controller ``ctl``, and its decay
    over a step ``dt`` [s], ``exp(-decay dt)`` (0 when off): once per formation and call."""
    on = ctl[C_GUARD] == 1.0 and ctl[C_AW] == 1.0
    return on, math.exp(-ctl[C_AWDECAY] * dt) if on else 0.0


@nb.njit(cache=True, inline="always")
def antiwindup(
    aw: np.ndarray,
    b: int,
    i: int,
    cmd: np.ndarray,
    applied: np.ndarray,
    act: np.ndarray,
    ctl: np.ndarray,
    ed: float,
) -> None:
    """Phase B's anti-windup of AUV ``i`` of formation ``b``: its widening ``aw (B, N)`` [m]
    advances one step (:func:`antiwindup_step`, ``ed`` from :func:`antiwindup_coefficients`) on
    the relative saturation of the command ``cmd`` against the ``applied`` input (after the
    actuator model and the faults; :func:`saturation_excess`)."""
    aw[b, i] = antiwindup_step(
        aw[b, i], saturation_excess(cmd, applied, act, b, i), ctl[C_AWGAIN], ctl[C_AWDECAY], ed
    )


#: Layout of a controller's per-AUV scratch (CS_SIZE floats from offset 21 i): W1, P, Q, the
#: desired velocity, zeta, zeta_0's rate, zeta_0 before the step.
CS_W1, CS_P, CS_Q, CS_VD, CS_ZE, CS_ZD, CS_Z0 = 0, 3, 6, 9, 12, 15, 18
CS_SIZE = 21


@nb.njit(cache=True, inline="always")
def control_begin(
    ctl: np.ndarray,
    x: np.ndarray,
    prm: np.ndarray,
    b: int,
    i: int,
    cth: float,
    sth: float,
    cps: float,
    sps: float,
    e: np.ndarray,
    ff: np.ndarray,
    b_i: float,
    ex: float,
    g0: np.ndarray,
    zeta0: np.ndarray,
    zeta1: np.ndarray,
    first: bool,
    fb: float,
    info: np.ndarray,
    cs: np.ndarray,
    tf: float,
    recovered_at: np.ndarray,
    aw: np.ndarray,
) -> None:
    """First part of one step of the PPC or backstepping law for AUV ``i`` of formation ``b``:
    the funnel, the mapping (22) and the virtual control (25).

    One step is ``control_begin`` for every AUV, then :func:`levant_steps` (all AUVs of the
    formation side by side: independent chains of square roots), then :func:`control_finish`
    for every AUV. The arrays are passed whole with the indices: in the compiled loop a view
    costs two atomic reference-count updates.

    Args:
        ctl: packed :class:`ControllerConfig`.
        x: states ``(B, N, 10)``; prm: packed vehicle parameters ``(B, N, P)``.
        b, i: the formation and the AUV.
        cth, sth, cps, sps: cosine and sine of its pitch ``x[b, i, 3]`` and yaw ``x[b, i, 4]``.
        e: perceived formation errors (19) ``(N, 3)`` [m] (row ``i`` is used).
        ff: ``sum_j (y_hat_j_dot + d_ij_dot)`` ``(N, 3)`` [m/s] (row ``i``).
        b_i: number of neighbours.
        ex: ``exp(-decay t)``, ``t`` the funnel time [s] (since the funnel started; the caller
            evaluates it once for all AUVs that share ``t``).
        g0: funnel initial half-widths ``(B, N, 3, 2)`` (upper, lower), set when ``first``.
        zeta0, zeta1: Levant differentiator states ``(B, N, 3)`` (set here when ``first``).
        fb: error-feedback gate in [0, 1] (0 holds during start-up, see ``startup``).
        info: output ``(N, N_INFO)``, row ``i``: W1 (3), upper (3), lower (3), zeta (3), zeta_0
            used (3) (W1 and the zetas written by :func:`control_finish`), the number of funnel
            recoveries of this step (``INFO_*``).
        cs: scratch ``(>= CS_SIZE N,)``, AUV ``i`` at ``CS_SIZE i`` (layout ``CS_*``).
        tf: the funnel time [s] (``ex = exp(-decay tf)``).
        recovered_at: ``(B, N, 3)`` funnel time of each channel's last recovery [s] (guards; 0:
            none).
        aw: ``(B, N)`` anti-windup widening of each AUV's funnel [m] (guards).
    """
    kind = ctl[C_KIND]
    if kind == CK_NONE:
        for c in range(3):
            info[i, INFO_W1 + c] = e[i, c]
            info[i, INFO_UP + c] = math.inf
            info[i, INFO_LO + c] = math.inf
            info[i, INFO_ZETA + c] = 0.0
            info[i, INFO_ZETA0 + c] = 0.0
        info[i, INFO_REC] = 0.0
        return
    o = CS_SIZE * i
    W1, PW, QQ, VD, ZE, Z0 = o + CS_W1, o + CS_P, o + CS_Q, o + CS_VD, o + CS_ZE, o + CS_Z0
    v, w = x[b, i, IX_V], x[b, i, IX_W]
    ell = prm[b, i, P_ELL]
    info[i, INFO_REC] = 0.0
    if kind == CK_PPC:
        if first:
            funnel_sides(ctl, e, i, g0, b, i)
        ginf, s = ctl[C_GINF], ctl[C_DECAY]
        guard = ctl[C_GUARD] == 1.0
        widen = aw[b, i] if guard and ctl[C_AW] == 1.0 else 0.0
        for c in range(3):
            exc = recovered_decay(ctl, recovered_at, b, i, c, ex, tf) if guard else ex
            up, dup = funnel_bound(g0[b, i, c, UP], ginf, s, exc)
            lo, dlo = funnel_bound(g0[b, i, c, LO], ginf, s, exc)
            ec = e[i, c]
            if guard:
                up, lo, dup, dlo = guarded_funnel(
                    ctl, g0, recovered_at, b, i, c, ec, up, lo, dup, dlo, widen, tf, info
                )
            hi_lim = up * (1.0 - ctl[C_CLAMP])
            lo_lim = -lo * (1.0 - ctl[C_CLAMP])
            if ec > hi_lim:
                ec = hi_lim
            elif ec < lo_lim:
                ec = lo_lim
            a = up - ec
            bb = lo + ec
            den = a * bb
            cs[W1 + c] = up * lo * ec / den
            den2 = den * den
            cs[PW + c] = (up * up * lo * lo + up * lo * ec * ec) / den2
            cs[QQ + c] = (
                -(lo * dup + dlo * up) * ec * ec * ec - (lo * lo * dup - up * up * dlo) * ec * ec
            ) / den2
            info[i, INFO_UP + c] = up
            info[i, INFO_LO + c] = lo
    else:
        for c in range(3):
            cs[W1 + c] = e[i, c]
            cs[PW + c] = 1.0
            cs[QQ + c] = 0.0
            info[i, INFO_UP + c] = math.inf
            info[i, INFO_LO + c] = math.inf
    # Eq. (25): desired virtual-point velocity, then zeta = J1*^-1 (...) with J1*^-1 =
    # diag(1, 1/ell^2, 1/ell^2) J1*^T (its columns are orthogonal with norms 1, ell, ell).
    j2x = -v * sps + w * sth * cps
    j2y = v * cps + w * sth * sps
    j2z = w * cth
    for c in range(3):
        cs[VD + c] = ((-fb * ctl[C_K1 + c] * cs[W1 + c] - cs[QQ + c]) / cs[PW + c] + ff[i, c]) / b_i
    vd0, vd1, vd2 = cs[VD] - j2x, cs[VD + 1] - j2y, cs[VD + 2] - j2z
    cs[ZE] = cth * cps * vd0 + cth * sps * vd1 - sth * vd2
    cs[ZE + 1] = (-sth * cps * vd0 - sth * sps * vd1 - cth * vd2) / ell
    cs[ZE + 2] = (-sps * vd0 + cps * vd1) / ell
    if ctl[C_ZLIM] > 0.0:
        # optional limits on the virtual control (not in the paper): surge speed [m/s],
        # pitch and yaw rates [rad/s]
        for c in range(3):
            lim = ctl[C_ZLIM + c]
            cs[ZE + c] = min(max(cs[ZE + c], -lim), lim)
    if ctl[C_THMAX] > 0.0:
        cs[ZE + 1] = pitch_envelope(cs[ZE + 1], x[b, i, IX_THETA], ctl[C_THMAX], ctl[C_KTH])
    if first:
        for c in range(3):
            zeta0[b, i, c] = cs[ZE + c]
            zeta1[b, i, c] = 0.0
    for c in range(3):
        cs[Z0 + c] = zeta0[b, i, c]


@nb.njit(cache=True, inline="always")
def levant_steps(
    ctl: np.ndarray,
    zeta0: np.ndarray,
    zeta1: np.ndarray,
    b: int,
    n_auv: int,
    cs: np.ndarray,
    dt: float,
) -> None:
    """Levant's differentiator (26) of every AUV of formation ``b`` over one step ``dt`` [s]:
    explicit Euler on ``n_sub`` substeps with the targets zeta (``cs``, from
    :func:`control_begin`) held. The discrete sqrt law chatters with an amplitude ~ s0 h,
    which M* would turn into input chatter; zeta_0's rate used is the mean over the step.
    ``zeta0, zeta1 (B, N, 3)`` advance in place. No-op without a controller."""
    if ctl[C_KIND] == CK_NONE:
        return
    s0, s1 = ctl[C_S0], ctl[C_S1]
    n_sub = int(ctl[C_NSUB])
    h = dt / n_sub
    # every AUV's three channels side by side: 3 N independent chains of square roots
    for sub in range(n_sub):
        for i in range(n_auv):
            o = CS_SIZE * i
            for c in range(3):
                z, z1, rate = _levant_substep(
                    zeta0[b, i, c], zeta1[b, i, c], cs[o + CS_ZE + c], s0, s1, h
                )
                zeta0[b, i, c] = z
                zeta1[b, i, c] = z1
                if sub == 0:
                    cs[o + CS_ZD + c] = rate
    if dt > 0.0:
        for i in range(n_auv):
            o = CS_SIZE * i
            for c in range(3):
                cs[o + CS_ZD + c] = (zeta0[b, i, c] - cs[o + CS_Z0 + c]) / dt


@nb.njit(cache=True, inline="always")
def control_finish(
    ctl: np.ndarray,
    x: np.ndarray,
    prm: np.ndarray,
    b: int,
    i: int,
    cth: float,
    sth: float,
    cps: float,
    sps: float,
    alpha: np.ndarray,
    b_i: float,
    fb: float,
    u: np.ndarray,
    info: np.ndarray,
    cs: np.ndarray,
) -> None:
    """Last part of one step (see :func:`control_begin`): the control law (28), after
    :func:`levant_steps`. ``alpha (3,)`` is the actuator's ``alpha`` of eq. (9); ``u (3,)``
    the output command [N, N m, N m]; ``info (N, N_INFO)`` row ``i`` gets W1 and the zetas.
    With the pitch envelope (guards), the pitch moment is then protected
    (:func:`_protect_pitch`)."""
    if ctl[C_KIND] == CK_NONE:
        for c in range(3):
            u[c] = 0.0
        return
    o = CS_SIZE * i
    W1, PW, ZE, ZD, Z0 = o + CS_W1, o + CS_P, o + CS_ZE, o + CS_ZD, o + CS_Z0
    uu, v, w, q, r = x[b, i, IX_U], x[b, i, IX_V], x[b, i, IX_W], x[b, i, IX_Q], x[b, i, IX_R]
    ell = prm[b, i, P_ELL]
    # J1*^T P W1.
    pw1x = fb * cs[PW] * cs[W1]
    pw1y = fb * cs[PW + 1] * cs[W1 + 1]
    pw1z = fb * cs[PW + 2] * cs[W1 + 2]
    jt0 = cth * cps * pw1x + cth * sps * pw1y - sth * pw1z
    jt1 = ell * (-sth * cps * pw1x - sth * sps * pw1y - cth * pw1z)
    jt2 = ell * (-sps * pw1x + cps * pw1y)
    m11, m22, m33 = prm[b, i, P_M], prm[b, i, P_M + 1], prm[b, i, P_M + 2]
    mq, mr = prm[b, i, P_M + 3], prm[b, i, P_M + 4]
    # C* nu*, D* nu* and g* of (27): the plant's own terms (dynamics.actuated_terms)
    c0, c1, c2, d0, d1, d2, g1 = actuated_terms(
        uu, v, w, q, r, sth, m11, m22, m33, prm[b, i, P_DQ], prm[b, i, P_DQ + 3],
        prm[b, i, P_DQ + 4], prm[b, i, P_DL], prm[b, i, P_DL + 3], prm[b, i, P_DL + 4],
        prm[b, i, P_WGM],
    )  # fmt: skip
    k2u, k2q, k2r = ctl[C_K2], ctl[C_K2 + 1], ctl[C_K2 + 2]
    u[0] = (-k2u * (uu - cs[Z0]) - b_i * jt0 + c0 + d0 + m11 * cs[ZD]) / alpha[0]
    u[1] = (-k2q * (q - cs[Z0 + 1]) - b_i * jt1 + c1 + d1 + g1 + mq * cs[ZD + 1]) / alpha[1]
    u[2] = (-k2r * (r - cs[Z0 + 2]) - b_i * jt2 + c2 + d2 + mr * cs[ZD + 2]) / alpha[2]
    for c in range(3):
        info[i, INFO_W1 + c] = cs[W1 + c]
        info[i, INFO_ZETA + c] = cs[ZE + c]
        info[i, INFO_ZETA0 + c] = cs[Z0 + c]
    if ctl[C_THMAX] > 0.0:
        # after the stores above, from fresh loads: reusing the law's terms (c1, d1, g1) here
        # would change how the compiler fuses the paper's law above, and so its last bits
        _protect_pitch(ctl, x, prm, b, i, alpha[1], u)


@nb.njit(cache=True, inline="always")
def _protect_pitch(
    ctl: np.ndarray, x: np.ndarray, prm: np.ndarray, b: int, i: int, alpha_q: float, u: np.ndarray
) -> None:
    """:func:`pitch_protection` of ``u[1]`` with the pitch dynamics of AUV ``i`` of ``b``."""
    uu, v, w, q, r = x[b, i, IX_U], x[b, i, IX_V], x[b, i, IX_W], x[b, i, IX_Q], x[b, i, IX_R]
    th = x[b, i, IX_THETA]
    # the pitch row of C* nu* + D* nu* + g* (dynamics.actuated_terms, as in the law)
    _, c_q, _, _, d_q, _, g_q = actuated_terms(
        uu, v, w, q, r, math.sin(th), prm[b, i, P_M], prm[b, i, P_M + 1], prm[b, i, P_M + 2],
        prm[b, i, P_DQ], prm[b, i, P_DQ + 3], prm[b, i, P_DQ + 4], prm[b, i, P_DL],
        prm[b, i, P_DL + 3], prm[b, i, P_DL + 4], prm[b, i, P_WGM],
    )  # fmt: skip
    h_q = c_q + d_q + g_q
    u[1] = pitch_protection(
        u[1], th, q, ctl[C_THMAX], ctl[C_KTH], ctl[C_K2 + 1], prm[b, i, P_M + 3], h_q, alpha_q
    )
