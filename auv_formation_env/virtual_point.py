"""Virtual control point, eqs. (3)-(4): the point ``ell`` ahead of the centre of mass.

.. math::

    y = H(\\eta) = [x + \\ell c_\\theta c_\\psi,\\;
                   y + \\ell c_\\theta s_\\psi,\\; z - \\ell s_\\theta]^T,
    \\qquad \\dot y = J_1^*(\\eta)\\,\\nu^* + J_2^*(\\eta, \\nu), \\quad \\nu^* = [u, q, r]^T

``det J1* = ell^2``, so the map from the actuated velocities to ``y_dot`` is always invertible.
``J2*``'s third entry is ``w cos(theta)`` (the paper prints ``w cos(psi)``; docs/model.md,
virtual control point).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .dynamics import pose_trig

__all__ = ["point", "j1_star", "j2_star", "point_rate"]


def point(eta: np.ndarray, ell: float | np.ndarray = 1.58) -> np.ndarray:
    """``H(eta)`` ``(..., 3)`` [m] for ``eta (..., 5)``, eq. (3)."""
    eta = np.asarray(eta, dtype=float)
    ell = np.asarray(ell, dtype=float)
    th, ps = eta[..., 3], eta[..., 4]
    return np.stack(
        [
            eta[..., 0] + ell * np.cos(th) * np.cos(ps),
            eta[..., 1] + ell * np.cos(th) * np.sin(ps),
            eta[..., 2] - ell * np.sin(th),
        ],
        axis=-1,
    )


def j1_star(eta: np.ndarray, ell: float | np.ndarray = 1.58) -> np.ndarray:
    """``J1*(eta)`` ``(..., 3, 3)``, eq. (4); maps ``[u, q, r]`` to ``y_dot``."""
    eta = np.asarray(eta, dtype=float)
    ell = np.asarray(ell, dtype=float)
    th, ps = eta[..., 3], eta[..., 4]
    cth, sth, cps, sps = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    j = np.empty(eta.shape[:-1] + (3, 3))
    j[..., 0, 0], j[..., 0, 1], j[..., 0, 2] = cth * cps, -ell * sth * cps, -ell * sps
    j[..., 1, 0], j[..., 1, 1], j[..., 1, 2] = cth * sps, -ell * sth * sps, ell * cps
    j[..., 2, 0], j[..., 2, 1], j[..., 2, 2] = -sth, -ell * cth, 0.0
    return j


def j2_star(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``J2*(eta, nu)`` ``(..., 3)`` [m/s], eq. (4): the part of ``y_dot`` from sway and heave."""
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    th, ps = eta[..., 3], eta[..., 4]
    v, w = nu[..., 1], nu[..., 2]
    return np.stack(
        [
            -v * np.sin(ps) + w * np.sin(th) * np.cos(ps),
            v * np.cos(ps) + w * np.sin(th) * np.sin(ps),
            w * np.cos(th),
        ],
        axis=-1,
    )


def point_rate(state: np.ndarray, ell: float | np.ndarray = 1.58) -> np.ndarray:
    """``y_dot = J1* nu* + J2*`` ``(..., 3)`` [m/s] for states ``(..., 10)``."""
    state = np.asarray(state, dtype=float)
    eta, nu = state[..., :5], state[..., 5:]
    nu_star = nu[..., [0, 3, 4]]
    return np.einsum("...ij,...j->...i", j1_star(eta, ell), nu_star) + j2_star(eta, nu)


@nb.njit(cache=True, inline="always")
def point_kernel_trig(
    x: np.ndarray,
    ell: float,
    cth: float,
    sth: float,
    cps: float,
    sps: float,
    y: np.ndarray,
    ydot: np.ndarray,
) -> None:
    """:func:`point_kernel` with the cosines and sines of pitch ``x[3]`` and yaw ``x[4]``
    given."""
    u, v, w, q, r = x[5], x[6], x[7], x[8], x[9]
    y[0] = x[0] + ell * cth * cps
    y[1] = x[1] + ell * cth * sps
    y[2] = x[2] - ell * sth
    ydot[0] = cth * cps * u - ell * sth * cps * q - ell * sps * r - v * sps + w * sth * cps
    ydot[1] = cth * sps * u - ell * sth * sps * q + ell * cps * r + v * cps + w * sth * sps
    ydot[2] = -sth * u - ell * cth * q + w * cth


@nb.njit(cache=True, inline="always")
def point_kernel(x: np.ndarray, ell: float, y: np.ndarray, ydot: np.ndarray) -> None:
    """Compiled ``H(eta)`` and ``y_dot`` of one state ``x (10,)`` into ``y, ydot (3,)``."""
    cth, sth, cps, sps = pose_trig(x[3], x[4])
    point_kernel_trig(x, ell, cth, sth, cps, sps, y, ydot)
