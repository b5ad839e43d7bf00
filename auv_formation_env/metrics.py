"""Metrics of a closed-loop run, all on the TRUE formation error (never the error a controller saw).

The core accumulates them inside the compiled loop at every step ``dt``; :func:`summarize` turns
the accumulators of one formation into a JSON-ready dict. Keys and units:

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
from typing import TYPE_CHECKING, Any

import numba as nb
import numpy as np

from .actuators import ACT_UMAX
from .controllers import C_DECAY, C_GINF, C_START, FS_ZERO, LO, UP, funnel
from .dynamics import IX_U, IX_W, IX_Z, N_STATE

if TYPE_CHECKING:
    from .core import Simulation

__all__ = [
    "summarize",
    "link_names",
    "AXES",
    "CHANNELS",
    "SUCCESS_INSIDE",
    "MetricsConfig",
    "accumulate",
    "accumulate_inputs",
    "accumulate_link",
    "held_exit_steps",
    "held_metrics",
]

#: Least fraction of the time from ``steady_from`` on that every AUV's true error must spend
#: inside its funnel for an episode to count as a success.
SUCCESS_INSIDE = 0.95

AXES = ("x", "y", "z")
CHANNELS = ("T1", "T4", "T5")

#: Per-AUV accumulators ``acc (B, N, N_ACC)``, 3 values (axes or channels) from each offset:
#: IAE, funnel exits, last time outside the settling band, steady-state max, max applied input,
#: saturated steps, input total variation, the previous applied input; then one value each: the
#: steps with the true error outside its funnel (any axis), the same from ``steady_from`` on, and
#: the funnel recoveries of the guarded controller.
A_IAE, A_EXIT, A_LASTV, A_SSMAX, A_MAXT, A_SAT, A_TV, A_PREVT = 0, 3, 6, 9, 12, 15, 18, 21
A_OUT, A_OUTSS, A_REC = 24, 25, 26
N_ACC = 27
#: Per-link accumulators ``lacc (B, L, N_LACC)``: packets sent, lost, dropped (overflow),
#: delivered; the sum and max of the newest sample's age; the last time the prediction's
#: position / velocity error was outside its band.
LK_SENT, LK_LOST, LK_OVER, LK_DELIV, LK_AGESUM, LK_AGEMAX, LK_SETP, LK_SETV = range(8)
N_LACC = 8
#: Per-formation accumulators ``facc (B, N_FACC)``: max over time of sum_i |e_i| per axis, and the
#: end of the last accumulated interval [s].
FA_MAXSUM, FA_END = 0, 3
N_FACC = 4
#: Packed :class:`MetricsConfig` ``(N_MPAR,)``.
M_SETTLE_BAND, M_STEADY_FROM, M_BAND_POS, M_BAND_VEL = range(4)
N_MPAR = 4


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
        """Packed ``(N_MPAR,)`` for the kernel (layout ``M_*``)."""
        out = np.empty(N_MPAR)
        out[M_SETTLE_BAND] = self.settle_band
        out[M_STEADY_FROM] = min(self.steady_from, 0.5 * horizon)
        out[M_BAND_POS] = self.pred_band_pos
        out[M_BAND_VEL] = self.pred_band_vel
        return out


# --------------------------------------------------------------------------------------------
# Accumulation inside the simulation kernel (inlined into core.step_formation)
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


def held_exit_steps(sim: Simulation, b: int, err: np.ndarray, horizon: float) -> int:
    """AUV-steps (of ``sim.dt``) from formation ``b``'s freeze to ``horizon`` [s] in which the
    true errors ``err (N, 3)`` [m], held, are outside each AUV's funnel (21) as the kernel counts
    them (``e >= upper`` or ``e <= -lower``), with the funnel's own clock (from ``t = 0``, or from
    the AUV's first post-start messages under ``funnel_start="first_message"``; an AUV whose
    funnel had not started by the freeze keeps its initial width)."""
    dt = sim.dt
    k0, k1 = int(sim.kb[b]), int(round(horizon / dt))
    if k1 <= k0:
        return 0
    t = np.arange(k0, k1) * dt  # (K,)
    ctl = sim.ctl
    fresh = sim.fresh[b]  # (N,) the funnel's start per AUV, < 0 if not started
    if ctl[C_START] == FS_ZERO:
        tf = np.broadcast_to(t[:, None], (t.size, fresh.size))
    else:
        tf = np.where(fresh[None, :] >= 0.0, t[:, None] - fresh[None, :], 0.0)
    # (K, N, 3, 2) half-widths from the metrics funnel's initial widths g0m (N, 3, 2)
    width, _ = funnel(tf[:, :, None, None], sim.g0m[b][None], ctl[C_GINF], ctl[C_DECAY])
    e = err[None]
    return int(np.count_nonzero((e >= width[..., UP]) | (e <= -width[..., LO])))


def held_metrics(
    sim: Simulation, b: int, m: dict[str, Any], last_err: np.ndarray, horizon: float
) -> dict[str, Any]:
    """The held metrics of formation ``b`` to ``horizon`` [s], from its :func:`summarize` dict
    ``m`` and the last finite true errors ``last_err (N, 3)`` [m] before it froze:
    ``iae_held`` (per axis, the IAE with that error held from the divergence to the horizon;
    ``iae`` when nothing diverged) and ``funnel_exit_steps_held`` (the funnel exit steps plus
    the remaining AUV-steps in which the held error is outside the still-shrinking funnel,
    :func:`held_exit_steps`). Diverging episodes so rank below bad but finished ones."""
    iae = dict(m["iae"])
    exits = m["funnel_exit_steps_total"]
    if m["diverged"]:
        rest = max(0.0, horizon - m["duration"])
        for c, ax in enumerate(AXES):
            iae[ax] += rest * float(np.abs(last_err[:, c]).sum())
        exits += held_exit_steps(sim, b, last_err, horizon)
    return {"iae_held": iae, "funnel_exit_steps_held": exits}


def link_names(sim: Simulation) -> list[str]:
    """``"i<-j"`` names of the AUV-to-AUV links, in the core's link order."""
    return [f"{i + 1}<-{j + 1}" for i, j in zip(sim.link_recv, sim.link_send, strict=True)]


def _settle(last: float, t_end: float, dt: float) -> float | None:
    if last >= t_end - 1.5 * dt:
        return None
    return round(max(0.0, last + dt), 10)


def _axes(values) -> dict[str, float]:
    return {ax: float(v) for ax, v in zip(AXES, values, strict=True)}


def _channels(values) -> dict[str, float]:
    return {ch: float(v) for ch, v in zip(CHANNELS, values, strict=True)}


def summarize(sim: Simulation, b: int = 0) -> dict[str, Any]:
    """The metrics of formation ``b`` of ``sim`` since its last reset (see the module docstring).

    Args:
        sim: a simulation that has been advanced at least one step.
        b: index of the formation in the batch.

    Returns:
        A JSON-serialisable dict with the keys of the module docstring, plus ``duration`` [s]
        and ``steps``.
    """
    if not 0 <= b < sim.n_b:
        raise IndexError(f"formation index {b} outside the batch of {sim.n_b}")
    steps = int(sim.kb[b])  # this formation's own steps (a diverged one stopped early)
    if steps < 1:
        raise ValueError("summarize needs a simulation advanced by at least one step")
    dt = sim.dt
    t_end = steps * dt
    acc, lacc = sim.acc[b], sim.lacc[b]
    n_samples = steps * sim.n_auv
    last = acc[:, A_LASTV : A_LASTV + 3].max(axis=0)
    out: dict[str, Any] = {
        "duration": t_end,
        "steps": steps,
        "iae": _axes(acc[:, A_IAE : A_IAE + 3].sum(axis=0)),
        "max_sum_abs_error": _axes(sim.facc[b, FA_MAXSUM : FA_MAXSUM + 3]),
        "settling_time": {ax: _settle(v, t_end, dt) for ax, v in zip(AXES, last, strict=True)},
        "steady_state_max_abs_error": _axes(acc[:, A_SSMAX : A_SSMAX + 3].max(axis=0)),
        "steady_state_from": float(sim.mpar[M_STEADY_FROM]),
        "funnel_exit_steps": {
            ax: int(v) for ax, v in zip(AXES, acc[:, A_EXIT : A_EXIT + 3].sum(axis=0), strict=True)
        },
        "max_abs_input": _channels(acc[:, A_MAXT : A_MAXT + 3].max(axis=0)),
        "saturated_fraction": _channels(acc[:, A_SAT : A_SAT + 3].sum(axis=0) / n_samples),
        "input_total_variation": _channels(acc[:, A_TV : A_TV + 3].sum(axis=0)),
    }
    out["funnel_exit_steps_total"] = int(sum(out["funnel_exit_steps"].values()))
    # steps k < steps with k dt >= steady_from (as the kernel counts them)
    k_ss = max(0, steps - math.ceil((float(sim.mpar[M_STEADY_FROM]) - 1e-9) / dt))
    out["inside_funnel_fraction"] = float(1.0 - acc[:, A_OUT].sum() / n_samples)
    steady = float(1.0 - acc[:, A_OUTSS].max() / k_ss) if k_ss > 0 else 1.0
    out["inside_funnel_fraction_steady"] = steady
    out["funnel_recoveries"] = int(acc[:, A_REC].sum())
    out["diverged"] = bool(sim.status[b] >= 0)
    out["success"] = bool(not out["diverged"] and steady >= SUCCESS_INSIDE)
    pred, links = {}, {}
    # phase A runs at steps 0..k, so k + 1 age samples
    n_obs = steps + 1
    for lk, name in enumerate(link_names(sim)):
        sp, sv = _settle(lacc[lk, LK_SETP], t_end, dt), _settle(lacc[lk, LK_SETV], t_end, dt)
        pred[name] = {
            "position": sp,
            "velocity": sv,
            "both": None if sp is None or sv is None else max(sp, sv),
        }
        links[name] = {
            "sent": int(lacc[lk, LK_SENT]),
            "lost": int(lacc[lk, LK_LOST]),
            "delivered": int(lacc[lk, LK_DELIV]),
            "overflow": int(lacc[lk, LK_OVER]),
            "mean_age": float(lacc[lk, LK_AGESUM] / n_obs),
            "max_age": float(lacc[lk, LK_AGEMAX]),
        }
    out["prediction_settling_time"] = pred
    out["links"] = links
    return _finite(out)


def _finite(obj):
    """Replace non-finite floats by ``None`` so that the dict is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
