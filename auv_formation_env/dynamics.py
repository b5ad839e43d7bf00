"""5-DOF underactuated AUV dynamics, eqs. (1)-(2) of the paper, corrected as in docs/model.md.

State per AUV, ``(..., 10)``:

=====  ======  ========  =====================================
index  symbol  unit      meaning
=====  ======  ========  =====================================
0      x       m         north position (NED)
1      y       m         east position (NED)
2      z       m         down position (NED)
3      theta   rad       pitch
4      psi     rad       yaw
5      u       m/s       surge velocity (body)
6      v       m/s       sway velocity (body, unactuated)
7      w       m/s       heave velocity (body, unactuated)
8      q       rad/s     pitch rate (body; the paper writes p)
9      r       rad/s     yaw rate (body)
=====  ======  ========  =====================================

Inputs: ``tau = [T1, T4, T5]`` (surge force N, pitch moment N m, yaw moment N m), the forces the
actuators actually apply; ``disturbance = Delta`` ``(..., 5)`` in the body frame on all five
channels [N, N, N, N m, N m].

.. math::

    \\dot\\eta = J(\\eta)\\,\\nu, \\qquad
    M \\dot\\nu + C(\\nu)\\nu + D(\\nu)\\nu + g(\\theta) = [T_1, 0, 0, T_4, T_5]^T + \\Delta

``C`` is the skew-symmetric form of docs/model.md (vehicle dynamics; the paper's row 4 is
misprinted), ``D`` is ``diag(X_u, Y_v, Z_w, M_q, N_r) |u| + diag(linear_damping)`` (dissipative;
the paper's minus sign in ``D*`` is a typo), ``g = [0, 0, 0, m g GM_L sin(theta), 0]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields

import numba as nb
import numpy as np

from .checks import is_count, is_nonnegative, is_positive, is_tuple_of
from .layout import PackedRow

__all__ = [
    "VehicleParams",
    "pack_params",
    "rhs",
    "step",
    "coriolis_matrix",
    "kinetic_energy",
    "potential_energy",
    "kinematics_matrix",
    "N_STATE",
    "N_PARAM",
    "VEHICLE_ROW",
    "actuated_terms",
]

N_STATE = 10
#: State layout (the module docstring's table).
IX_X, IX_Y, IX_Z, IX_THETA, IX_PSI, IX_U, IX_V, IX_W, IX_Q, IX_R = range(N_STATE)
#: Packed vehicle parameters ``Simulation.prm (B, N, N_PARAM)``, one row per AUV
#: (:meth:`VehicleParams.to_array`); channels in the order surge, sway, heave, pitch, yaw.
VEHICLE_ROW = PackedRow(
    "prm",
    [
        ("mass", 5, "kg, kg m^2", "m11, m22, m33, m_q, m_r: masses and inertias incl. added"),
        ("quadratic_damping", 5, "kg/m, kg m", "X_u, Y_v, Z_w, M_q, N_r: damping times |u|"),
        ("linear_damping", 5, "kg/s, kg m^2/s", "linear damping"),
        ("restoring", 1, "N m", "restoring moment coefficient m g GM_L"),
        ("ell", 1, "m", "distance of the virtual control point ahead of the centre of mass"),
    ],
)
P_M = VEHICLE_ROW.offset("mass")
P_DQ = VEHICLE_ROW.offset("quadratic_damping")
P_DL = VEHICLE_ROW.offset("linear_damping")
P_WGM = VEHICLE_ROW.offset("restoring")
P_ELL = VEHICLE_ROW.offset("ell")
N_PARAM = VEHICLE_ROW.width


@dataclass(frozen=True)
class VehicleParams:
    """Physical and hydrodynamic parameters of one AUV (Tables 1-2, read as in docs/model.md).

    Attributes:
        mass: dry mass ``m`` [kg] (Table 1), used with ``nabla = m / rho`` for restoring.
        rho: water density [kg/m^3].
        gravity: gravitational acceleration [m/s^2].
        gm_l: longitudinal metacentric height ``GM_L`` [m].
        length: hull length ``L`` [m] (informative; used for plotting).
        m11: surge mass incl. added mass [kg].
        m22: sway mass incl. added mass [kg].
        m33: heave mass incl. added mass [kg].
        m_q: pitch inertia incl. added inertia [kg m^2] (Table 2's ``m44``).
        m_r: yaw inertia incl. added inertia [kg m^2] (Table 2's ``m55``).
        x_u: surge damping coefficient, multiplied by ``|u|`` [kg/m].
        y_v: sway damping coefficient, multiplied by ``|u|`` [kg/m].
        z_w: heave damping coefficient, multiplied by ``|u|`` [kg/m].
        m_qq: pitch damping coefficient, multiplied by ``|u|`` [kg m].
        n_r: yaw damping coefficient, multiplied by ``|u|`` [kg m].
        linear_damping: optional linear damping ``(surge, sway, heave, pitch, yaw)``
            [kg/s, kg/s, kg/s, kg m^2/s, kg m^2/s]; zero in the paper (docs/model.md, vehicle
            dynamics: at ``u = 0`` nothing else damps sway, heave, pitch or yaw).
        ell: distance of the virtual control point ahead of the centre of mass [m], eq. (3);
            not given by the paper, 1.58 m reproduces Table 5's maxima (docs/model.md, virtual
            control point).
    """

    mass: float = 183.0
    rho: float = 1024.0
    gravity: float = 9.81
    gm_l: float = 0.0217
    length: float = 2.55
    m11: float = 188.0
    m22: float = 263.0
    m33: float = 263.0
    m_q: float = 271.0
    m_r: float = 271.0
    x_u: float = 16.65
    y_v: float = 149.68
    z_w: float = 142.23
    m_qq: float = 220.92
    n_r: float = 252.83
    linear_damping: tuple[float, float, float, float, float] = field(
        default=(0.0, 0.0, 0.0, 0.0, 0.0)
    )
    ell: float = 1.58

    def __post_init__(self) -> None:
        for name in ("mass", "rho", "gravity", "length", "m11", "m22", "m33", "m_q", "m_r", "ell"):
            value = getattr(self, name)
            if not is_positive(value):
                raise ValueError(
                    f"vehicle parameter '{name}' must be a finite number > 0, got {value!r}"
                )
        for name in ("gm_l", "x_u", "y_v", "z_w", "m_qq", "n_r"):
            value = getattr(self, name)
            if not is_nonnegative(value):
                raise ValueError(
                    f"vehicle parameter '{name}' must be a finite number >= 0, got {value!r}"
                )
        if not is_tuple_of(self.linear_damping, 5, is_nonnegative):
            raise ValueError(
                "vehicle parameter 'linear_damping' must be 5 finite numbers >= 0 "
                f"(surge, sway, heave, pitch, yaw), got {self.linear_damping!r}"
            )
        object.__setattr__(self, "linear_damping", tuple(float(v) for v in self.linear_damping))

    @classmethod
    def paper(cls) -> VehicleParams:
        """The paper's vehicle (Tables 1-2 with the reading of docs/model.md)."""
        return cls()

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all parameters (the keys a scenario file accepts)."""
        return tuple(f.name for f in fields(cls))

    @property
    def restoring(self) -> float:
        """Restoring moment coefficient ``rho g nabla GM_L = m g GM_L`` [N m]."""
        return self.mass * self.gravity * self.gm_l

    @property
    def mass_matrix_diag(self) -> np.ndarray:
        """Diagonal of ``M`` ``(5,)`` [kg, kg, kg, kg m^2, kg m^2]."""
        return np.array([self.m11, self.m22, self.m33, self.m_q, self.m_r])

    def to_array(self) -> np.ndarray:
        """Pack into the kernels' float64 row ``(N_PARAM,)`` (:data:`VEHICLE_ROW`)."""
        return VEHICLE_ROW.pack(
            {
                "mass": self.mass_matrix_diag,
                "quadratic_damping": (self.x_u, self.y_v, self.z_w, self.m_qq, self.n_r),
                "linear_damping": self.linear_damping,
                "restoring": self.restoring,
                "ell": self.ell,
            }
        )

    def to_dict(self) -> dict:
        """Plain dict of the parameters (for TOML/JSON)."""
        d = asdict(self)
        d["linear_damping"] = list(self.linear_damping)
        return d


ParamsLike = VehicleParams | Sequence[VehicleParams] | np.ndarray


def pack_params(params: ParamsLike, n: int | None = None) -> np.ndarray:
    """Packed parameters ``(n, N_PARAM)`` from one ``VehicleParams`` (repeated ``n`` times), a
    sequence of them (one per AUV), or an already packed array."""
    if isinstance(params, VehicleParams):
        return np.tile(params.to_array(), (1 if n is None else n, 1))
    if isinstance(params, np.ndarray):
        arr = np.asarray(params, dtype=float)
        if arr.ndim < 1 or arr.shape[-1] != N_PARAM:
            raise ValueError(f"packed params must have last dimension {N_PARAM}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("packed params contain NaN or inf")
        for k, name in enumerate(("m11", "m22", "m33", "m_q", "m_r")):
            if np.any(arr[..., P_M + k] <= 0.0):
                raise ValueError(f"packed params: mass '{name}' (column {P_M + k}) must be > 0")
        return arr
    rows = [p.to_array() for p in params]
    if not rows:
        raise ValueError("params: an empty sequence of VehicleParams")
    if n is not None and len(rows) != n:
        raise ValueError(f"params: got {len(rows)} VehicleParams for {n} AUVs")
    return np.stack(rows)


@nb.njit(cache=True, inline="always")
def pose_trig(th: float, ps: float) -> tuple[float, float, float, float]:
    """``(cos th, sin th, cos ps, sin ps)`` of pitch ``th`` and yaw ``ps`` [rad] (libm)."""
    return math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)


@nb.njit(cache=True, inline="always")
def cis(d: float) -> tuple[float, float]:
    """``(cos d, sin d)`` of a small angle [rad]: Taylor to d^7 for |d| <= 0.1 (error < 3e-13),
    libm beyond."""
    if abs(d) <= 0.1:
        d2 = d * d
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 / 720.0))
        sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 / 5040.0)))
        return cd, sd
    return math.cos(d), math.sin(d)


@nb.njit(cache=True, inline="always")
def rotate_by(c: float, s: float, cd: float, sd: float) -> tuple[float, float]:
    """``(cos(a + d), sin(a + d))`` from ``c = cos a, s = sin a`` and ``cd = cos d,
    sd = sin d`` (one rotation by ``d``, for an angle step that is applied more than once)."""
    return c * cd - s * sd, s * cd + c * sd


@nb.njit(cache=True, inline="always")
def rotate(c: float, s: float, d: float) -> tuple[float, float]:
    """``(cos(a + d), sin(a + d))`` from ``c = cos a, s = sin a``, ``d`` by :func:`cis`."""
    cd, sd = cis(d)
    return rotate_by(c, s, cd, sd)


@nb.njit(cache=True, inline="always")
def position_rate(
    u: float, v: float, w: float, cth: float, sth: float, cps: float, sps: float
) -> tuple[float, float, float]:
    """The position rows of eq. (1), ``(x, y, z)_dot = J(eta) nu`` [m/s], from the body
    velocities ``u, v, w`` and the cos/sin of pitch and yaw."""
    return (
        cth * cps * u - sps * v + sth * cps * w,
        cth * sps * u + cps * v + sps * sth * w,
        -sth * u + cth * w,
    )


@nb.njit(cache=True, inline="always")
def actuated_terms(
    u: float,
    v: float,
    w: float,
    q: float,
    r: float,
    sth: float,
    m11: float,
    m22: float,
    m33: float,
    dq_u: float,
    dq_q: float,
    dq_r: float,
    dl_u: float,
    dl_q: float,
    dl_r: float,
    wgm: float,
) -> tuple[float, float, float, float, float, float, float]:
    """The rows of the actuated channels (surge, pitch, yaw) of eq. (2)'s ``C(nu) nu``,
    ``D(nu) nu`` and ``g``: ``(C*_u, C*_q, C*_r, D*_u, D*_q, D*_r, g*_q)`` [N, N m], from
    ``nu = (u, v, w, q, r)``, ``sin(theta)``, the masses, the ``|u|``-proportional damping
    ``dq_*``, the linear damping ``dl_*`` and ``wgm = m g GM_L``. The plant (:func:`_deriv`) and
    the control law (28) (``controllers.control_finish``) both use it: one implementation."""
    au = abs(u)
    return (
        m33 * w * q - m22 * v * r,
        (m11 - m33) * u * w,
        (m22 - m11) * u * v,
        (dq_u * au + dl_u) * u,
        (dq_q * au + dl_q) * q,
        (dq_r * au + dl_r) * r,
        wgm * sth,
    )


@nb.njit(cache=True, inline="always")
def _deriv(u, v, w, q, r, cth, sth, cps, sps, f0, f1, f2, f3, f4, p):  # pragma: no cover
    """Eqs. (1)-(2) on scalars: ``nu = (u, v, w, q, r)``, the cos/sin of pitch and yaw, the
    body forces ``f = (T1 + D_u, D_v, D_w, T4 + D_q, T5 + D_r)`` and the packed parameters."""
    m11, m22, m33, mq, mr = p[P_M], p[P_M + 1], p[P_M + 2], p[P_M + 3], p[P_M + 4]
    au = abs(u)
    xd, yd, zd = position_rate(u, v, w, cth, sth, cps, sps)
    return (
        # Eq. (1): eta_dot = J(eta) nu.
        xd,
        yd,
        zd,
        q,
        r / cth,
        # Eq. (2) with the skew-symmetric C of docs/model.md and dissipative D.
        (f0 - (m33 * w * q - m22 * v * r) - (p[P_DQ] * au + p[P_DL]) * u) / m11,
        (f1 - m11 * u * r - (p[P_DQ + 1] * au + p[P_DL + 1]) * v) / m22,
        (f2 + m11 * u * q - (p[P_DQ + 2] * au + p[P_DL + 2]) * w) / m33,
        (f3 - (m11 - m33) * u * w - (p[P_DQ + 3] * au + p[P_DL + 3]) * q - p[P_WGM] * sth) / mq,
        (f4 - (m22 - m11) * u * v - (p[P_DQ + 4] * au + p[P_DL + 4]) * r) / mr,
    )


@nb.njit(cache=True, inline="always")
def _stage(u, v, w, q, r, ct, st, cp, sp, k, h, f0, f1, f2, f3, f4, p):  # pragma: no cover
    """The derivative at the RK4 stage ``x + h k``: ``nu + h k_nu``, pitch and yaw rotated by
    ``h k[3]`` and ``h k[4]`` from the start's cos/sin."""
    c_t, s_t = rotate(ct, st, h * k[3])
    c_p, s_p = rotate(cp, sp, h * k[4])
    return _deriv(
        u + h * k[5], v + h * k[6], w + h * k[7], q + h * k[8], r + h * k[9],
        c_t, s_t, c_p, s_p, f0, f1, f2, f3, f4, p,
    )  # fmt: skip


@nb.njit(cache=True, inline="always")
def rhs(x: np.ndarray, tau: np.ndarray, dist: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Time derivative of one AUV's state ``x (10,)`` into ``out (10,)``, eqs. (1)-(2)."""
    ct, st, cp, sp = pose_trig(x[3], x[4])
    k = _deriv(
        x[5], x[6], x[7], x[8], x[9], ct, st, cp, sp,
        tau[0] + dist[0], dist[1], dist[2], tau[1] + dist[3], tau[2] + dist[4], p,
    )  # fmt: skip
    for c in range(N_STATE):
        out[c] = k[c]


@nb.njit(cache=True, inline="always")
def rk4_inplace(
    x: np.ndarray,
    tau: np.ndarray,
    dist: np.ndarray,
    p: np.ndarray,
    dt: float,
    ct: float,
    st: float,
    cp: float,
    sp: float,
) -> None:
    """One classical RK4 step of ``x`` in place, inputs held over the step (zero-order hold);
    ``ct, st, cp, sp`` are the cosine and sine of the pitch ``x[3]`` and yaw ``x[4]``.

    The stages run on scalars (nothing goes through memory between them). The derivative
    depends on the pose only through pitch and yaw, whose stage cosines and sines come from the
    start's by :func:`rotate` (one libm call per angle and step instead of four).
    """
    f0, f1, f2 = tau[0] + dist[0], dist[1], dist[2]
    f3, f4 = tau[1] + dist[3], tau[2] + dist[4]
    u, v, w, q, r = x[5], x[6], x[7], x[8], x[9]
    a = _deriv(u, v, w, q, r, ct, st, cp, sp, f0, f1, f2, f3, f4, p)
    h = 0.5 * dt
    b = _stage(u, v, w, q, r, ct, st, cp, sp, a, h, f0, f1, f2, f3, f4, p)
    c = _stage(u, v, w, q, r, ct, st, cp, sp, b, h, f0, f1, f2, f3, f4, p)
    d = _stage(u, v, w, q, r, ct, st, cp, sp, c, dt, f0, f1, f2, f3, f4, p)
    w6 = dt / 6.0
    for m in range(N_STATE):
        x[m] = x[m] + w6 * (a[m] + 2.0 * b[m] + 2.0 * c[m] + d[m])


@nb.njit(cache=True)
def _rhs_flat(x, tau, dist, p, out):  # pragma: no cover - thin compiled loop
    for m in range(x.shape[0]):
        rhs(x[m], tau[m], dist[m], p[m], out[m])


@nb.njit(cache=True)
def _step_flat(x, tau, dist, p, dt, n_sub):  # pragma: no cover - thin compiled loop
    h = dt / n_sub
    for m in range(x.shape[0]):
        for _ in range(n_sub):
            ct, st, cp, sp = pose_trig(x[m, 3], x[m, 4])
            rk4_inplace(x[m], tau[m], dist[m], p[m], h, ct, st, cp, sp)


def _flatten_inputs(state, tau, disturbance, params):
    state = np.asarray(state, dtype=float)
    if state.ndim < 1 or state.shape[-1] != N_STATE:
        raise ValueError(f"state must have shape (..., 10) = [eta, nu], got {state.shape}")
    lead = state.shape[:-1]
    tau = np.asarray(tau, dtype=float)
    dist = np.zeros(5) if disturbance is None else np.asarray(disturbance, dtype=float)
    if tau.shape[-1:] != (3,):
        raise ValueError(f"tau must have shape (..., 3) = [T1, T4, T5], got {tau.shape}")
    if dist.shape[-1:] != (5,):
        raise ValueError(
            f"disturbance must have shape (..., 5) in the body frame, got {dist.shape}"
        )
    n = lead[-1] if lead else 1
    packed = pack_params(params, n if not isinstance(params, np.ndarray) else None)
    if isinstance(params, VehicleParams):
        packed = packed[0]
    try:
        tau_b = np.broadcast_to(tau, lead + (3,))
        dist_b = np.broadcast_to(dist, lead + (5,))
        p_b = np.broadcast_to(packed, lead + (N_PARAM,))
    except ValueError as exc:
        raise ValueError(
            f"cannot broadcast tau {tau.shape}, disturbance {dist.shape} and params "
            f"{packed.shape} to the state's leading shape {lead}"
        ) from exc
    for name, arr in (("state", state), ("tau", tau), ("disturbance", dist)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
    m = int(np.prod(lead)) if lead else 1
    return (
        lead,
        np.ascontiguousarray(state.reshape(m, N_STATE)),
        np.ascontiguousarray(tau_b.reshape(m, 3)),
        np.ascontiguousarray(dist_b.reshape(m, 5)),
        np.ascontiguousarray(p_b.reshape(m, N_PARAM)),
    )


def rhs_batch(
    state: np.ndarray,
    tau: np.ndarray,
    disturbance: np.ndarray | None = None,
    params: ParamsLike | None = None,
) -> np.ndarray:
    """State derivative ``(..., 10)`` of eqs. (1)-(2) for states ``(..., 10)``.

    Args:
        state: ``[eta, nu]`` ``(..., 10)``, SI units (see module docstring).
        tau: applied ``[T1, T4, T5]`` ``(..., 3)`` [N, N m, N m], broadcast to the state.
        disturbance: body-frame ``Delta`` ``(..., 5)`` [N, N, N, N m, N m]; ``None`` is zero.
        params: one :class:`VehicleParams`, one per AUV (length ``state.shape[-2]``), or packed
            ``(..., N_PARAM)``; ``None`` is the paper's vehicle.
    """
    params = VehicleParams.paper() if params is None else params
    lead, x, t, d, p = _flatten_inputs(state, tau, disturbance, params)
    out = np.empty_like(x)
    _rhs_flat(x, t, d, p, out)
    return out.reshape(lead + (N_STATE,))


def step(
    state: np.ndarray,
    tau: np.ndarray,
    disturbance: np.ndarray | None,
    dt: float,
    params: ParamsLike | None = None,
    substeps: int = 1,
) -> np.ndarray:
    """Advance AUV states by ``dt`` with classical RK4 (inputs held over the step).

    Args:
        state: ``[eta, nu]`` ``(..., 10)``: ``[x, y, z, theta, psi]`` [m, m, m, rad, rad] in NED
            and ``[u, v, w, q, r]`` [m/s, m/s, m/s, rad/s, rad/s] in the body frame.
        tau: applied ``[T1, T4, T5]`` ``(..., 3)`` [N, N m, N m] (after the actuator model).
        disturbance: body-frame ``Delta`` ``(..., 5)`` [N, N, N, N m, N m]; ``None`` is zero.
        dt: step [s], > 0.
        params: one :class:`VehicleParams` for all, a sequence of ``N = state.shape[-2]`` of
            them (a heterogeneous fleet), or packed ``(..., N_PARAM)``; ``None`` is the paper's.
        substeps: RK4 steps of ``dt / substeps`` each.

    Returns:
        The new state, same shape as ``state`` (a new array).
    """
    if not is_positive(dt):
        raise ValueError(f"dt must be a finite number > 0 [s], got {dt!r}")
    if not is_count(substeps):
        raise ValueError(f"substeps must be >= 1, got {substeps!r}")
    params = VehicleParams.paper() if params is None else params
    lead, x, t, d, p = _flatten_inputs(state, tau, disturbance, params)
    x = x.copy()
    _step_flat(x, t, d, p, float(dt), int(substeps))
    return x.reshape(lead + (N_STATE,))


def coriolis_matrix(nu: np.ndarray, params: VehicleParams | None = None) -> np.ndarray:
    """Skew-symmetric Coriolis-centripetal matrix ``C(nu)`` ``(..., 5, 5)`` (docs/model.md form)."""
    p = VehicleParams.paper() if params is None else params
    nu = np.asarray(nu, dtype=float)
    u, v, w = nu[..., 0], nu[..., 1], nu[..., 2]
    c = np.zeros(nu.shape[:-1] + (5, 5))
    c[..., 0, 3] = p.m33 * w
    c[..., 0, 4] = -p.m22 * v
    c[..., 1, 4] = p.m11 * u
    c[..., 2, 3] = -p.m11 * u
    c[..., 3, 0] = -p.m33 * w
    c[..., 3, 2] = p.m11 * u
    c[..., 4, 0] = p.m22 * v
    c[..., 4, 1] = -p.m11 * u
    return c


def kinematics_matrix(eta: np.ndarray) -> np.ndarray:
    """``J(eta)`` ``(..., 5, 5)`` of eq. (1)."""
    eta = np.asarray(eta, dtype=float)
    th, ps = eta[..., 3], eta[..., 4]
    cth, sth, cps, sps = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    j = np.zeros(eta.shape[:-1] + (5, 5))
    j[..., 0, 0], j[..., 0, 1], j[..., 0, 2] = cth * cps, -sps, sth * cps
    j[..., 1, 0], j[..., 1, 1], j[..., 1, 2] = cth * sps, cps, sps * sth
    j[..., 2, 0], j[..., 2, 2] = -sth, cth
    j[..., 3, 3] = 1.0
    j[..., 4, 4] = 1.0 / cth
    return j


def kinetic_energy(state: np.ndarray, params: VehicleParams | None = None) -> np.ndarray:
    """``1/2 nu^T M nu`` ``(...)`` [J]."""
    p = VehicleParams.paper() if params is None else params
    nu = np.asarray(state, dtype=float)[..., 5:]
    return 0.5 * np.sum(p.mass_matrix_diag * nu**2, axis=-1)


def potential_energy(state: np.ndarray, params: VehicleParams | None = None) -> np.ndarray:
    """Restoring potential ``m g GM_L (1 - cos theta)`` ``(...)`` [J], whose gradient is ``g``."""
    p = VehicleParams.paper() if params is None else params
    theta = np.asarray(state, dtype=float)[..., 3]
    return p.restoring * (1.0 - np.cos(theta))
