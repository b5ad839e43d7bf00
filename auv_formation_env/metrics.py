"""Metrics of a closed-loop run, all on the TRUE formation error (never the error a controller saw).

The core accumulates them inside the compiled loop at every step ``dt`` (this module's
:func:`accumulate` and its siblings, counters at the positions of :mod:`.layout`);
:func:`auv_formation_env.runner.summarize` turns the accumulators of one formation into a
JSON-ready dict. Keys and units:

``iae`` [m s]
    Per axis, ``sum_i int_0^T |e_i| dt`` (left Riemann sum at ``dt``), the paper's IAE.
``max_sum_abs_error`` [m]
    Per axis, ``max_t sum_i |e_i(t)|``, the paper's "max" of Table 5.
``settling_time`` [s]
    Per axis, the first time after which every AUV's ``|e|`` stays within ``settle_band``
    (0.1 m); ``null`` when still outside at the end.
``steady_state_max_abs_error`` [m]
    Per axis, ``max |e_i(t)|`` over AUVs and ``t >= steady_from`` (60 s, at most half the horizon).
``funnel_exit_steps``
    Per axis, the number of (AUV, step) pairs with the true error on or outside the funnel.
``max_abs_input`` [N, N m, N m]
    Per channel (T1, T4, T5), the largest applied input over AUVs and time.
``saturated_fraction``
    Per channel, the fraction of (AUV, step) pairs whose command exceeded the limit.
``input_total_variation`` [N, N m, N m]
    Per channel, ``sum_i sum_k |T_i(t_k+1) - T_i(t_k)|`` of the applied inputs.
``prediction_settling_time`` [s]
    Per link ``"i<-j"``, the first time after which the estimate of ``j``'s position stays
    within ``pred_band_pos`` (0.1 m) and its velocity ``[u, v, w]`` within ``pred_band_vel``
    (0.05 m/s) of the truth; ``null`` when still outside at the end.
``links``
    Per link: packets sent, lost, delivered and dropped for overflow; mean and max age [s] of the
    newest received sample.
``inside_funnel_fraction``
    Fraction of AUV-time (AUV, step pairs) with the true error inside the funnel on every axis.
``inside_funnel_fraction_steady``
    The same from ``steady_from`` on, for the worst AUV (the smallest over AUVs).
``funnel_recoveries``
    Number of funnel recoveries of the guarded controller (over AUVs and axes; 0 without guards).
``diverged``
    Whether the formation diverged (a vehicle at 90 deg pitch, or a non-finite state).
``success``
    Not diverged, and every AUV's true error inside its funnel for at least
    :data:`SUCCESS_INSIDE` (95 %) of the time from ``steady_from`` on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .actuators import ACT_UMAX
from .controllers import LO, UP
from .dynamics import IX_U, IX_W, IX_Z, N_STATE
from .layout import (
    A_EXIT,
    A_IAE,
    A_LASTV,
    A_MAXT,
    A_OUT,
    A_OUTSS,
    A_PREVT,
    A_SAT,
    A_SSMAX,
    A_TV,
    FA_END,
    FA_MAXSUM,
    LK_AGEMAX,
    LK_AGESUM,
    LK_SETP,
    LK_SETV,
    METRICS_ROW,
)

__all__ = [
    "AXES",
    "CHANNELS",
    "SUCCESS_INSIDE",
    "MetricsConfig",
    "accumulate",
    "accumulate_inputs",
    "accumulate_link",
]

#: Least fraction of the time from ``steady_from`` on that every AUV's true error must spend
#: inside its funnel for an episode to count as a success.
SUCCESS_INSIDE = 0.95

AXES = ("x", "y", "z")
CHANNELS = ("T1", "T4", "T5")


@dataclass(frozen=True)
class MetricsConfig:
    """Thresholds of the in-kernel metrics.

    Attributes:
        settle_band: formation-error band for the settling time [m] (the paper's 0.1 m).
        steady_from: start of the steady-state window [s]; clipped to half the horizon.
        pred_band_pos: prediction position-error band for the link settling time [m].
        pred_band_vel: prediction velocity-error band for the link settling time [m/s, rad/s].
    """

    settle_band: float = 0.1
    steady_from: float = 60.0
    pred_band_pos: float = 0.1
    pred_band_vel: float = 0.05

    def to_array(self, horizon: float) -> np.ndarray:
        """Packed ``(N_MPAR,)`` for the kernel (:data:`~auv_formation_env.layout.METRICS_ROW`);
        ``horizon`` [s] clips ``steady_from``."""
        return METRICS_ROW.pack(
            {
                "settle_band": self.settle_band,
                "steady_from": min(self.steady_from, 0.5 * horizon),
                "pred_band_pos": self.pred_band_pos,
                "pred_band_vel": self.pred_band_vel,
            }
        )


# --------------------------------------------------------------------------------------------
# Accumulation inside the simulation kernel (inlined into kernel.step_formation)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def accumulate(
    acc: np.ndarray,
    facc: np.ndarray,
    o_err: np.ndarray,
    o_fun: np.ndarray,
    b: int,
    t: float,
    dt: float,
    settle_band: float,
    t_steady: float,
) -> None:
    """The error metrics of the interval ``[t, t + dt)`` of formation ``b``, on the TRUE errors
    ``o_err (B, N, 3)`` [m] of phase A at ``t`` and the funnel ``o_fun (B, N, 3, 2)`` (upper,
    lower) [m]: IAE (left Riemann sum), funnel exits, the last time outside ``settle_band``,
    the steady-state max from ``t_steady`` [s], ``max sum_i |e_i|`` (``facc``), and the steps
    with an AUV's error outside its funnel on any axis (all, and from ``t_steady``)."""
    facc[b, FA_END] = t + dt
    for c in range(3):
        fs = 0.0
        for i in range(o_err.shape[1]):
            ec = o_err[b, i, c]
            fs += abs(ec)
            acc[b, i, A_IAE + c] += abs(ec) * dt
            if ec >= o_fun[b, i, c, UP] or ec <= -o_fun[b, i, c, LO]:
                acc[b, i, A_EXIT + c] += 1.0
            if abs(ec) > settle_band:
                acc[b, i, A_LASTV + c] = t
            if t >= t_steady - 1e-9:
                acc[b, i, A_SSMAX + c] = max(acc[b, i, A_SSMAX + c], abs(ec))
        facc[b, FA_MAXSUM + c] = max(facc[b, FA_MAXSUM + c], fs)
    for i in range(o_err.shape[1]):
        outside = False
        for c in range(3):
            ec = o_err[b, i, c]
            if ec >= o_fun[b, i, c, UP] or ec <= -o_fun[b, i, c, LO]:
                outside = True
        if outside:
            acc[b, i, A_OUT] += 1.0
            if t >= t_steady - 1e-9:
                acc[b, i, A_OUTSS] += 1.0


@nb.njit(cache=True, inline="always")
def accumulate_inputs(
    acc: np.ndarray,
    b: int,
    i: int,
    k: int,
    ucmd: np.ndarray,
    tau: np.ndarray,
    act: np.ndarray,
) -> None:
    """The input metrics of AUV ``i`` of formation ``b`` at step ``k``: the command ``ucmd (3,)``
    and the applied input ``tau (3,)`` [N, N m, N m], limits from the packed actuators
    ``act (B, N, N_ACT)``: max applied, saturated steps (command beyond the limit), total
    variation of the applied input."""
    for c in range(3):
        acc[b, i, A_MAXT + c] = max(acc[b, i, A_MAXT + c], abs(tau[c]))
        if abs(ucmd[c]) > act[b, i, ACT_UMAX + c]:
            acc[b, i, A_SAT + c] += 1.0
        if k > 0:
            acc[b, i, A_TV + c] += abs(tau[c] - acc[b, i, A_PREVT + c])
        acc[b, i, A_PREVT + c] = tau[c]


@nb.njit(cache=True, inline="always")
def accumulate_link(
    lacc: np.ndarray,
    o_est: np.ndarray,
    o_age: np.ndarray,
    b: int,
    lk: int,
    t: float,
    age: float,
    phi: np.ndarray,
    x: np.ndarray,
    j: int,
    band_p: float,
    band_v: float,
) -> None:
    """Link ``lk`` of formation ``b`` at ``t``: store its estimate ``phi[lk] (10,)`` of sender
    ``j`` into ``o_est (B, L, 10)`` and the newest sample's ``age`` [s] into ``o_age (B, L)``;
    accumulate the age, and the last time the estimate's position (velocity ``u, v, w``) error
    against the truth ``x (B, N, 10)`` exceeded ``band_p`` [m] (``band_v`` [m/s])."""
    o_age[b, lk] = age
    lacc[b, lk, LK_AGESUM] += age
    lacc[b, lk, LK_AGEMAX] = max(lacc[b, lk, LK_AGEMAX], age)
    pe_p = 0.0
    pe_v = 0.0
    for c in range(N_STATE):
        dlt = phi[lk, c] - x[b, j, c]
        o_est[b, lk, c] = phi[lk, c]
        if c <= IX_Z:  # position x, y, z
            pe_p += dlt * dlt
        elif c >= IX_U and c <= IX_W:  # velocity u, v, w
            pe_v += dlt * dlt
    if math.sqrt(pe_p) > band_p:
        lacc[b, lk, LK_SETP] = t
    if math.sqrt(pe_v) > band_v:
        lacc[b, lk, LK_SETV] = t
