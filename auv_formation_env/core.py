"""The batched closed-loop simulation core: one compiled kernel for B formations of N AUVs.

:class:`Simulation` owns all mutable state of a batch: the vehicle states ``(B, N, 10)``, the
acoustic links (packets in flight, with send and arrival times), each receiver's history of
arrived messages, the estimators' and controllers' states, the Gauss-Markov currents and the
metric accumulators. The paper reproduction, ``simulate``, the PettingZoo env and the vector env
all drive this one core.

One step at ``t_k = k dt`` has two phases.

A. *Sense and decide at* ``t_k``: every link whose period divides ``k`` sends the sender's state
   ``x_j(t_k)`` (unless the packet is lost); packets whose arrival time is ``<= t_k`` are
   delivered (in send order: an acoustic modem is a FIFO channel, a packet never overtakes an
   earlier one); each receiver's estimator gives ``Phi_hat_j(t_k)``; the controllers compute the
   reference command ``u_ref(t_k)``; true formation errors feed the metrics and the recorder.
B. *Act over* ``[t_k, t_k+1)``: the command (``u_ref``, ``u_ref + residual`` or a direct action)
   goes through the actuator model; the vehicles advance one RK4 step with the input and the
   disturbance held (zero-order hold).

:meth:`Simulation.reset` runs phase A at ``t_0``; :meth:`Simulation.advance` runs ``n`` times
(B, then A at the new time), so the observation is always current.

Delays are *receive-time* delays as in the paper: at time ``t`` a link delivers the state sent at
``t - tau(t)`` (to the step's resolution), i.e. a packet sent at ``s`` arrives at the ``a`` with
``a - tau(a) = s``. The ``acoustic`` model uses ``distance(s) / sound_speed + processing + jitter``
from the send time. Before ``t = 0`` the vehicles rested at their initial states and were
transmitting, so every receiver starts with a history of its neighbours' initial states whose
newest sample is ``tau(0)`` old.

Randomness (losses, jitter, currents) is counter-based (:mod:`auv_formation_env.rng`): the same
seed gives the same trajectory bit for bit, alone or in any batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import attrgetter

import numba as nb
import numpy as np

from .actuators import ACT_ALPHA, apply_kernel
from .checks import is_count, is_seed
from .communication import (
    L_MAXDELAY,
    L_PERIOD,
    LINK_KEY,
    deliver,
    pack_links,
    prestart,
    prestart_delays,
    send,
)
from .controllers import (
    C_DECAY,
    C_GINF,
    CS_SIZE,
    INFO_REC,
    INFO_W1,
    INFO_ZETA,
    INFO_ZETA0,
    LO,
    N_INFO,
    UP,
    ControllerConfig,
    antiwindup,
    antiwindup_coefficients,
    control_begin,
    control_finish,
    feedback_gate,
    funnel_bound,
    funnel_sides,
    funnel_time,
    levant_steps,
)
from .disturbances import GM_SIGMA, current, force, gm_coefficients, gm_step
from .dynamics import IX_PSI, IX_THETA, N_STATE, pack_params, pose_trig, rk4_inplace
from .estimators import (
    E_AICEVERY,
    E_AICW,
    E_KIND,
    E_N,
    E_SEL,
    E_SMOOTH,
    E_SPACING,
    EK_ORACLE,
    OS_AIC,
    EstimatorConfig,
    estimate_link,
)
from .faults import actuator_faults, pack_faults
from .formation import TR_POS, TR_VEL, error, references
from .kernel_options import (
    KERNEL_FP,
    Held,
    borrow,
    call_address,
    carve,
    entry_address,
    fetch_add,
    hold,
)
from .layout import (
    A_LASTV,
    A_REC,
    LK_SETP,
    LK_SETV,
    M_BAND_POS,
    M_BAND_VEL,
    M_SETTLE_BAND,
    M_STEADY_FROM,
)
from .metrics import (
    MetricsConfig,
    accumulate,
    accumulate_inputs,
    accumulate_link,
)
from .rng import formation_keys
from .scenario import Scenario, ScenarioError
from .state import GROUPS as STATE_GROUPS
from .state import ControlState, EstimatorState, LinkState, Outputs, Plant, Sizes
from .threads import announce_compile, announce_done, call_kernel

__all__ = ["Simulation", "Records", "MODES", "MetricsConfig"]

#: Action modes: how an external action combines with the reference command (name -> kernel
#: code; the one table, :data:`auv_formation_env.env_core.ACTION_MODES` is this dict).
MODES = {"reference": 0, "residual": 1, "direct": 2}
MODE_REFERENCE, MODE_RESIDUAL, MODE_DIRECT = MODES["reference"], MODES["residual"], MODES["direct"]

#: Largest memory the link buffers of one Simulation may take [bytes].
MAX_BUFFER_BYTES = 4 * 2**30

#: ``Simulation.o_zeta (B, N, 6)``: zeta (25), then zeta_0 used by the control law.
OZ_ZETA, OZ_ZETA0 = 0, 3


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


# --------------------------------------------------------------------------------------------
# Compiled kernel
# --------------------------------------------------------------------------------------------


def _run_group(
    kb: np.ndarray,
    active: np.ndarray,
    n_iter: int,
    prepare: bool,
    dt: float,
    mode: int,
    rec_every: int,
) -> tuple:
    """The kernel's ``run`` group (call it with keywords): each formation's step index
    ``kb (B,)`` int64 (advanced in place), the formations to step ``active (B,)`` bool, the
    steps per formation ``n_iter`` (B then A; with ``prepare``, phase A once at the current
    step, a reset), the step ``dt`` [s], the :data:`MODES` code ``mode`` and the record stride
    ``rec_every`` [steps]. A plain tuple: a namedtuple costs 1.2 us per call."""
    return (kb, active, n_iter, prepare, dt, mode, rec_every)


#: The kernel's argument groups: each is a plain tuple of these attributes of the Simulation
#: (of :class:`Records` for ``rec``), unpacked by position at the top of :func:`_kernel`
#: (tests/test_core.py ties every unpacked name to its field). Plain tuples, not namedtuples:
#: numba 0.68 drops writes to arrays reached through a namedtuple field, or through a tuple
#: unpacking ``a, b, ... = group``, in a parallel function (its dead-code elimination does not
#: see them alias the arguments), and types a namedtuple argument in Python, which doubles the
#: call's overhead. Only ``name = group[k]`` keeps the alias.
KERNEL_GROUPS = {
    "run": ("kb", "active", "n_iter", "prepare", "dt", "mode", "rec_every"),
    "topo": (
        "edge_recv", "edge_send", "edge_link", "auv_ptr", "auv_edges", "link_recv", "link_send",
    ),
    "par": (
        "prm", "act", "lrow", "lsig", "dsig", "dscale", "gm", "osig", "leadsig", "keys", "faults",
        "lead_tab", "off_tab", "dist_tab", "ctl", "est", "mpar",
    ),
    "plant": Plant.names(),
    "ctrl": ControlState.names(),
    "links": LinkState.names(),
    "est_state": EstimatorState.names(),
    "out": Outputs.names(),
    "rec": tuple("rec_" + f.name for f in fields(Records)),
    "scratch": ("work_f", "work_i"),
}  # fmt: skip
_GET = {g: attrgetter(*names) for g, names in KERNEL_GROUPS.items() if g not in ("run", "rec")}
_GET_REC = attrgetter(*(f.name for f in fields(Records)))


@nb.njit(cache=True, inline="always")
def _trig(x, b, i, out):
    """``out[i] = (cos, sin)`` of pitch and yaw of ``x[b, i]``."""
    out[i, 0], out[i, 1], out[i, 2], out[i, 3] = pose_trig(x[b, i, IX_THETA], x[b, i, IX_PSI])


@nb.njit(cache=True, inline="always")
def _command(mode, u_ref, u_ext, b, i, out):
    """The command ``out (3,)`` of AUV ``i``: the reference, reference + action, or the action."""
    for c in range(3):
        if mode == MODE_REFERENCE:
            out[c] = u_ref[b, i, c]
        elif mode == MODE_RESIDUAL:
            out[c] = u_ref[b, i, c] + u_ext[b, i, c]
        else:
            out[c] = u_ext[b, i, c]


@nb.njit(cache=True, inline="always")
def _diverged(x, b, i):
    """A non-finite state or a pitch at +-90 deg (where the kinematics are singular)."""
    ok = True
    for c in range(N_STATE):
        if not math.isfinite(x[b, i, c]):
            ok = False
    return not ok or abs(x[b, i, IX_THETA]) >= 0.5 * math.pi - 1e-6


# error_model="numpy": divisions need no Python ZeroDivisionError checks (non-finite states are
# caught by the status check instead).
# fastmath: only the flags that keep IEEE semantics for NaN/inf (the status check needs them) and
# the order of every sum (reassoc is off): fused multiply-adds, reciprocal multiplication, no
# signed zeros. 14 % faster on one thread; results move in the last digits (paper run: IAE equal
# to 7 digits, input total variation to 4-5), and stay bit for bit reproducible on one machine.
def scratch_size(
    n_auv: int, n_links: int, n_edges: int, p_ord: int, n_aic: int, n_fc: int
) -> tuple[int, int]:
    """Lengths ``(floats, integers)`` of one formation's rows of the work buffers, the layout
    that :func:`step_formation` carves them in."""
    n, nl, p = n_auv, n_links, p_ord
    floats = (
        12 * 3 + 2 * 5 + 3 * n + CS_SIZE * n + (p + 2) + (2 * p + 2) + n_aic
        + n * (3 + 3 + 3 + N_INFO) + nl * N_STATE + N_STATE * (p + 2 + n_aic + n_fc + 1)
        + n_edges * 6 + 4 * n + 8 * nl
    )  # fmt: skip
    return floats, (p + 2) + n_aic + nl


@nb.njit(cache=True, **KERNEL_FP)
def step_formation(b, groups):
    """Advance formation ``b`` ``n_iter`` steps (phase B, then phase A at the new time; the
    module docstring), or with ``prepare`` run phase A once at its current step.

    The one compiled body of the simulation: :func:`_kernel` calls it by address, never inlines
    it, on whichever thread takes formation ``b``, so every thread gives the same bits. The
    groups are :data:`KERNEL_GROUPS`; the arrays, shapes and units are :class:`Simulation`'s
    (and :class:`Records`').
    """
    # ---- the groups, unpacked by position (never through a tuple unpacking: see KERNEL_GROUPS)
    run = groups[0]
    topo = groups[1]
    par = groups[2]
    plant = groups[3]
    ctrl = groups[4]
    links = groups[5]
    est_state = groups[6]
    out = groups[7]
    rec = groups[8]
    scratch = groups[9]
    kb = borrow(run[0])
    n_iter = run[2]
    prepare = run[3]
    dt = run[4]
    mode = run[5]
    rec_every = run[6]
    edge_send = borrow(topo[1])
    edge_link = borrow(topo[2])
    auv_ptr = borrow(topo[3])
    auv_edges = borrow(topo[4])
    link_recv = borrow(topo[5])
    link_send = borrow(topo[6])
    prm = borrow(par[0])
    act = borrow(par[1])
    lrow = borrow(par[2])
    lsig = borrow(par[3])
    dsig = borrow(par[4])
    dscale = borrow(par[5])
    gm = borrow(par[6])
    osig = borrow(par[7])
    leadsig = borrow(par[8])
    keys = borrow(par[9])
    faults = borrow(par[10])
    lead_tab = borrow(par[11])
    off_tab = borrow(par[12])
    dist_tab = borrow(par[13])
    ctl = borrow(par[14])
    est = borrow(par[15])
    mpar = borrow(par[16])
    x = borrow(plant[0])
    x0 = borrow(plant[1])
    u_ext = borrow(plant[2])
    gm_state = borrow(plant[3])
    status = borrow(plant[4])
    u_ref = borrow(ctrl[0])
    g0 = borrow(ctrl[1])
    g0m = borrow(ctrl[2])
    zeta0 = borrow(ctrl[3])
    zeta1 = borrow(ctrl[4])
    fresh = borrow(ctrl[5])
    foff = borrow(ctrl[6])
    aw = borrow(ctrl[7])
    q_state = borrow(links[0])
    q_send = borrow(links[1])
    q_arr = borrow(links[2])
    q_head = borrow(links[3])
    q_cnt = borrow(links[4])
    last_arr = borrow(links[5])
    ge_bad = borrow(links[6])
    r_state = borrow(links[7])
    r_send = borrow(links[8])
    r_newest = borrow(links[9])
    r_n = borrow(links[10])
    n_state = borrow(links[11])
    n_send = borrow(links[12])
    beta = borrow(est_state[0])
    qbeta = borrow(est_state[1])
    p_sel = borrow(est_state[2])
    o_err = borrow(out[0])
    o_seen = borrow(out[1])
    o_fun = borrow(out[2])
    o_w1 = borrow(out[3])
    o_zeta = borrow(out[4])
    o_est = borrow(out[5])
    o_age = borrow(out[6])
    o_rel = borrow(out[7])
    o_cmd = borrow(out[8])
    o_app = borrow(out[9])
    acc = borrow(out[10])
    lacc = borrow(out[11])
    facc = borrow(out[12])
    o_lead = borrow(out[13])
    o_off = borrow(out[14])
    rec_t = borrow(rec[0])
    rec_state = borrow(rec[1])
    rec_error = borrow(rec[2])
    rec_seen = borrow(rec[3])
    rec_upper = borrow(rec[4])
    rec_lower = borrow(rec[5])
    rec_w1 = borrow(rec[6])
    rec_zeta = borrow(rec[7])
    rec_zeta0 = borrow(rec[8])
    rec_command = borrow(rec[9])
    rec_applied = borrow(rec[10])
    rec_pred_error = borrow(rec[11])
    rec_age = borrow(rec[12])
    work_f = borrow(scratch[0])
    work_i = borrow(scratch[1])
    # ---- sizes and settings shared by the batch
    n_auv = x.shape[1]
    n_links, n_edges = link_recv.shape[0], edge_send.shape[0]
    p_ord, n_fc = beta.shape[3], int(est[E_N])
    oracle = est[E_KIND] == EK_ORACLE
    smooth, spacing = est[E_SMOOTH] == 1.0, est[E_SPACING]
    n_aic = int(est[E_AICW]) + p_ord + 1 if est[E_SEL] == OS_AIC else 1
    aic_steps = max(1, int(round(est[E_AICEVERY] / dt)))
    n_rec = rec_t.shape[0]
    use_dist_tab = dist_tab.shape[0] > 0
    n_tab = max(lead_tab.shape[0], off_tab.shape[0], dist_tab.shape[0])
    settle_band, t_ss = mpar[M_SETTLE_BAND], mpar[M_STEADY_FROM]
    band_p, band_v = mpar[M_BAND_POS], mpar[M_BAND_VEL]
    g_inf, decay = ctl[C_GINF], ctl[C_DECAY]
    # ---- the formation's scratch: views of its rows of the work buffers (layout: scratch_size)
    wf = work_f[b]
    wi = work_i[b]
    o = 0
    tau, o = carve(wf, o, (3,))  # applied input [N, N m]
    ucmd, o = carve(wf, o, (3,))  # commanded input
    dist, o = carve(wf, o, (5,))
    dbase, o = carve(wf, o, (5,))
    y0, o = carve(wf, o, (3,))
    y0d, o = carve(wf, o, (3,))
    yi, o = carve(wf, o, (3,))
    yid, o = carve(wf, o, (3,))
    yj, o = carve(wf, o, (3,))
    yjd, o = carve(wf, o, (3,))
    yh, o = carve(wf, o, (3,))
    yhd, o = carve(wf, o, (3,))
    alpha, o = carve(wf, o, (3,))
    ukern, o = carve(wf, o, (3,))
    tfa, o = carve(wf, o, (n_auv,))  # funnel times
    exa, o = carve(wf, o, (n_auv,))  # their exp(-decay t)
    fba, o = carve(wf, o, (n_auv,))  # feedback gates
    cscr, o = carve(wf, o, (CS_SIZE * n_auv,))
    gf, o = carve(wf, o, (p_ord + 2,))
    work, o = carve(wf, o, (2 * p_ord + 2,))
    gfa, o = carve(wf, o, (n_aic,))
    e_seen, o = carve(wf, o, (n_auv, 3))  # perceived errors (19)
    e_true, o = carve(wf, o, (n_auv, 3))  # true errors (19)
    ff, o = carve(wf, o, (n_auv, 3))  # feed-forward
    info, o = carve(wf, o, (n_auv, N_INFO))
    phi, o = carve(wf, o, (n_links, N_STATE))  # the links' estimates
    g, o = carve(wf, o, (N_STATE, p_ord + 2))
    ga, o = carve(wf, o, (N_STATE, n_aic))
    vpath, o = carve(wf, o, (N_STATE, n_fc + 1))
    offv, o = carve(wf, o, (n_edges, 6))
    # cos/sin of every AUV's pitch and yaw, kept current with the state: RK4, the virtual
    # points and the controller share them (one libm call per angle and step)
    trg, o = carve(wf, o, (n_auv, 4))
    # per link: cos/sin of the newest received pitch and yaw (the forecast's start; valid
    # while hkey[l] is the newest slot, reset by every delivery) and of the estimate
    htrig, o = carve(wf, o, (n_links, 4))
    etrig, o = carve(wf, o, (n_links, 4))
    oi = 0
    gi, oi = carve(wi, oi, (p_ord + 2,))
    gia, oi = carve(wi, oi, (n_aic,))
    hkey, oi = carve(wi, oi, (n_links,))
    if o != wf.shape[0] or oi != wi.shape[0]:  # never write outside the buffers
        raise ValueError("the work buffers are not sized by scratch_size")
    hkey[:] = -1
    for i in range(n_auv):
        _trig(x, b, i, trg)
    gm_on, phi_gm, kick = gm_coefficients(gm, b, dt)
    aw_on, ed_aw = antiwindup_coefficients(ctl, dt)
    k = kb[b]
    for _ in range(n_iter):
        if status[b] >= 0:
            break
        if not prepare:
            # ========== phase B: act over [t_k, t_k+1) ==========
            t = k * dt
            accumulate(acc, facc, o_err, o_fun, b, t, dt, settle_band, t_ss)
            current(dsig, dscale, b, t, dbase)  # the same for every AUV
            rr = k // rec_every
            do_rec = k % rec_every == 0 and rr < n_rec
            for i in range(n_auv):
                _command(mode, u_ref, u_ext, b, i, ucmd)
                apply_kernel(ucmd, act, b, i, tau)  # eqs. (6)-(8)
                actuator_faults(faults, b, i, t, tau)
                if aw_on:  # the guards' anti-windup widening
                    antiwindup(aw, b, i, ucmd, tau, act, ctl, ed_aw)
                force(dbase, gm_state, dist_tab, use_dist_tab, min(k, n_tab - 1), b, i, dist)
                rk4_inplace(
                    x[b, i], tau, dist, prm[b, i], dt, trg[i, 0], trg[i, 1], trg[i, 2],
                    trg[i, 3],
                )  # fmt: skip
                _trig(x, b, i, trg)
                accumulate_inputs(acc, b, i, k, ucmd, tau, act)
                for c in range(3):
                    o_cmd[b, i, c] = ucmd[c]
                    o_app[b, i, c] = tau[c]
                    if do_rec:
                        rec_command[b, rr, i, c] = ucmd[c]
                        rec_applied[b, rr, i, c] = tau[c]
                if gm_on:
                    gm_step(gm_state, gm, keys[b], b, i, k, n_auv, phi_gm, kick)
                if _diverged(x, b, i):
                    status[b] = k
            k += 1
            if status[b] >= 0:
                break
        # ========== phase A: sense and decide at t_k ==========
        t = k * dt
        references(lead_tab, off_tab, leadsig, osig, b, min(k, n_tab - 1), t, y0, y0d, offv)
        for c in range(3):  # the references now, for on-board views (onboard.py)
            o_lead[b, TR_POS + c] = y0[c]
            o_lead[b, TR_VEL + c] = y0d[c]
        for ed in range(n_edges):
            for c in range(6):
                o_off[b, ed, c] = offv[ed, c]
        lkey = keys[b] ^ LINK_KEY
        dt_adapt = 0.0 if prepare else dt
        aic_now = not prepare and k % aic_steps == 0
        for lk in range(n_links):
            j, ir = link_send[lk], link_recv[lk]
            send(
                b, lk, k, t, ir, j, lkey, x, lrow, lsig, faults, ge_bad, q_state, q_send,
                q_arr, q_head, q_cnt, last_arr, lacc,
            )  # fmt: skip
            if deliver(
                b, lk, t, spacing, smooth, q_state, q_send, q_arr, q_head, q_cnt, r_state,
                r_send, r_newest, r_n, n_state, n_send, lacc,
            ):  # fmt: skip
                hkey[lk] = -1
            prestart(b, lk, t, dt, ir, j, x0, lrow, lsig, n_send)
            age = t - n_send[b, lk]
            estimate_link(
                est, b, lk, j, t, dt_adapt, aic_now, age, x, trg, n_state, r_state, r_send,
                r_newest, r_n, beta, qbeta, p_sel, phi, etrig, htrig, hkey, g, gi, gf, work, ga,
                gia, gfa, vpath,
            )  # fmt: skip
            accumulate_link(lacc, o_est, o_age, b, lk, t, age, phi, x, j, band_p, band_v)
        rr = k // rec_every
        do_rec = k % rec_every == 0 and rr < n_rec
        if do_rec and b == 0:
            rec_t[rr] = t
        for i in range(n_auv):
            error(
                i, b, x, prm, trg, phi, etrig, y0, y0d, offv, auv_ptr, auv_edges, edge_send,
                edge_link, yi, yid, yh, yhd, yj, yjd, e_seen, e_true, ff, o_rel,
            )  # fmt: skip
            tfa[i] = funnel_time(
                ctl, oracle, fresh, b, i, t, auv_ptr, auv_edges, edge_link, r_send, r_newest
            )
            # the funnel's exp, once for the AUVs that share a funnel time
            if i > 0 and tfa[i] == tfa[i - 1]:
                exa[i] = exa[i - 1]
            else:
                exa[i] = math.exp(-decay * tfa[i])
            fba[i] = feedback_gate(ctl, fresh, b, i)
            control_begin(
                ctl, x, prm, b, i, trg[i, 0], trg[i, 1], trg[i, 2], trg[i, 3], e_seen, ff,
                float(auv_ptr[i + 1] - auv_ptr[i]), exa[i], g0, zeta0, zeta1, k == 0, fba[i],
                info, cscr, tfa[i], foff, aw,
            )  # fmt: skip
            acc[b, i, A_REC] += info[i, INFO_REC]
        levant_steps(ctl, zeta0, zeta1, b, n_auv, cscr, dt)  # all AUVs side by side
        for i in range(n_auv):
            for c in range(3):
                alpha[c] = act[b, i, ACT_ALPHA + c]  # eq. (9); mu E = 1 with the paper's
            control_finish(
                ctl, x, prm, b, i, trg[i, 0], trg[i, 1], trg[i, 2], trg[i, 3], alpha,
                float(auv_ptr[i + 1] - auv_ptr[i]), fba[i], ukern, info, cscr,
            )  # fmt: skip
            # the metrics' funnel: from the true initial error's sign (the controller's at
            # t = 0, where every estimate equals the truth)
            if k == 0:
                funnel_sides(ctl, e_true, i, g0m, b, i)
            for c in range(3):
                up, _ = funnel_bound(g0m[b, i, c, UP], g_inf, decay, exa[i])
                lo, _ = funnel_bound(g0m[b, i, c, LO], g_inf, decay, exa[i])
                u_ref[b, i, c] = ukern[c]
                o_err[b, i, c] = e_true[i, c]
                o_seen[b, i, c] = e_seen[i, c]
                o_fun[b, i, c, UP] = up
                o_fun[b, i, c, LO] = lo
                o_w1[b, i, c] = info[i, INFO_W1 + c]
                o_zeta[b, i, OZ_ZETA + c] = info[i, INFO_ZETA + c]
                o_zeta[b, i, OZ_ZETA0 + c] = info[i, INFO_ZETA0 + c]
                if do_rec:
                    rec_error[b, rr, i, c] = e_true[i, c]
                    rec_seen[b, rr, i, c] = e_seen[i, c]
                    rec_upper[b, rr, i, c] = up
                    rec_lower[b, rr, i, c] = lo
                    rec_w1[b, rr, i, c] = info[i, INFO_W1 + c]
                    rec_zeta[b, rr, i, c] = info[i, INFO_ZETA + c]
                    rec_zeta0[b, rr, i, c] = info[i, INFO_ZETA0 + c]
            if do_rec:
                for c in range(N_STATE):
                    rec_state[b, rr, i, c] = x[b, i, c]
        if do_rec:
            for lk in range(n_links):
                rec_age[b, rr, lk] = o_age[b, lk]
                for c in range(N_STATE):
                    rec_pred_error[b, rr, lk, c] = o_est[b, lk, c] - x[b, link_send[lk], c]
    kb[b] = k


@nb.njit(cache=True, nogil=True, **KERNEL_FP)
def _kernel(body, held, rec, run, counter, n_b, chunk):
    """The compiled body at address ``body`` (:func:`step_formation`, see
    :func:`~auv_formation_env.kernel_options.entry_address`) for the active formations of the
    runs of ``chunk`` formations it takes from the shared ``counter (1,)`` int64 (atomically),
    until all ``n_b`` are taken; without the GIL. One thread with a zero counter and
    ``chunk = n_b`` steps the whole batch; several threads calling it at once share the batch
    (:mod:`auv_formation_env.threads`).

    The body's groups (:data:`KERNEL_GROUPS`) come as ``run`` (a tuple), ``rec.static`` (the
    ``rec`` group) and ``held.static`` (every other group, in order), both
    :class:`~auv_formation_env.kernel_options.Held`: about 90 arrays unboxed as two pointers on
    every call of an env."""
    static = held.static
    groups = (run,) + static[:-1] + (rec.static, static[-1])
    active = run[1]
    while True:
        lo = fetch_add(counter, chunk)
        if lo >= n_b:
            return
        for b in range(lo, min(lo + chunk, n_b)):
            if active[b]:
                call_address(body, (np.uint64(b), groups))


def _body_address(groups: tuple, held: Held, rec: Held) -> int:
    """:func:`step_formation`'s entry point for these groups' types, and its driver
    :func:`_kernel` (``held`` and ``rec`` holding the groups after ``run``) ready (compiled on
    first use, announced on stderr, or loaded from numba's cache)."""
    args = (np.uint64(0), groups)
    announce_compile(step_formation, args, "simulation")
    address = entry_address(step_formation, args)
    idle = np.ones(1, np.int64)  # a taken counter: the driver compiles or loads, steps nothing
    _kernel(address, held, rec, groups[0], idle, 0, 1)
    announce_done("simulation")
    return address


def _as_scenarios(scenarios: Scenario | Sequence[Scenario], batch: int | None) -> list[Scenario]:
    if isinstance(scenarios, Scenario):
        return [scenarios] * (1 if batch is None else int(batch))
    out = list(scenarios)
    if not out or not all(isinstance(s, Scenario) for s in out):
        raise ScenarioError("Simulation needs a Scenario or a non-empty sequence of Scenarios")
    if batch is not None and batch != len(out):
        raise ScenarioError(f"batch={batch} but {len(out)} scenarios were given")
    first = out[0]
    for s in out[1:]:
        if s.graph != first.graph:
            raise ScenarioError("all scenarios of a batch must share the graph (N and edges)")
        if s.dt != first.dt:
            raise ScenarioError("all scenarios of a batch must share dt")
    return out


def _shared_function(values: list, what: str):
    first = values[0]
    if any(v is not first for v in values[1:]):
        raise ScenarioError(
            f"{what}: a user function must be the same object across a batch (it is tabulated once)"
        )
    return first


class Simulation:
    """B formations of one graph, advanced together by a compiled kernel.

    Args:
        scenarios: one :class:`~auv_formation_env.scenario.Scenario` (repeated ``batch``
            times) or one per formation (same graph and ``dt``; anything else may differ).
        controller: the reference controller's settings.
        estimator: the neighbour-state estimator's settings.
        batch: number of formations ``B`` when one scenario is given (default 1).
        seeds: one integer seed per formation ``(B,)``; default ``scenario.seed + b``.
        mode: ``"reference"`` (actions ignored), ``"residual"`` (action added to the reference
            command before the actuator) or ``"direct"`` (action is the command) [N, N m].
        metrics: thresholds of the in-kernel metrics.
        max_steps: steps the user-function tables cover (default: the horizon).
        buffer_delay: size the link buffers for delays up to this [s] (default: the scenarios'
            bounds); needed when :meth:`set_scenario` will bring longer delays.

    Attributes (arrays are the simulation's own, changed in place; copy before keeping):
        state: ``(B, N, 10)`` true states ``[eta, nu]`` (the array ``x``).
        t: current time [s]; ``k`` the step index; ``times`` ``(B,)``, ``kb`` ``(B,)`` int
            per formation.
        state_groups: the mutable state, one dataclass per kernel group
            (:mod:`auv_formation_env.state`, where each array has its shape, unit and
            meaning); each array is also an attribute of the same name:
            ``plant`` (x, x0, u_ext, gm_state, status), ``ctrl`` (u_ref, g0, g0m, zeta0, zeta1,
            fresh, foff, aw), ``links`` (q_state, q_send, q_arr, q_head, q_cnt, last_arr,
            ge_bad, r_state, r_send, r_newest, r_n, n_state, n_send), ``est_state`` (beta,
            qbeta, p_sel) and ``out`` (o_err, o_seen, o_fun, o_w1, o_zeta, o_est, o_age, o_rel,
            o_cmd, o_app, acc, lacc, facc, o_lead, o_off).

    The arrays set up once from the scenarios (kernel groups ``topo`` and ``par``; ``E``
    edges, ``L`` links, ``F`` faults, ``S`` terms of a packed signal, ``T`` table rows):

    | array | shape | meaning |
    |---|---|---|
    | `edge_recv`, `edge_send` | `(E,)` | receiving and sending AUV per edge (-1: the leader) |
    | `edge_link` | `(E,)` | the edge's link (-1: from the leader) |
    | `auv_ptr`, `auv_edges` | `(N + 1,)`, `(E,)` | the edges into each AUV (CSR) |
    | `link_recv`, `link_send` | `(L,)` | receiving and sending AUV of each link |
    | `prm` | `(B, N, P_N)` | packed vehicle parameters (`dynamics.P_*`) |
    | `act` | `(B, N, 10)` | packed actuators (`actuators.ACT_*`) |
    | `lrow`, `lsig` | `(B, L, ...)` | packed links and their delay signals (`communication.L_*`) |
    | `dsig`, `dscale`, `gm` | `(B, 5, S)`, `(B,)`, `(B, ...)` | currents: signals, scale, GM |
    | `osig`, `leadsig` | `(B, E, 3, S)`, `(B, 3, S)` | offsets and leader as packed signals |
    | `keys` | `(B,)` | the formations' random-stream keys (from the seeds) |
    | `faults` | `(B, F, ...)` | packed faults (`faults.pack_faults`) |
    | `lead_tab`, `off_tab`, `dist_tab` | `(T, ...)` | user functions tabulated per step |
    | `ctl`, `est`, `mpar` | `(29,)`, `(...)`, `(...)` | packed controller, estimator, metrics |
    | `work_f`, `work_i` | `(B, ...)` | the kernel's scratch per formation (`scratch_size`) |
    """

    def __init__(
        self,
        scenarios: Scenario | Sequence[Scenario],
        controller: ControllerConfig | None = None,
        estimator: EstimatorConfig | None = None,
        batch: int | None = None,
        seeds: Sequence[int] | np.ndarray | None = None,
        mode: str = "reference",
        metrics: MetricsConfig | None = None,
        max_steps: int | None = None,
        buffer_delay: float | None = None,
    ) -> None:
        if batch is not None and not is_count(batch):
            raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
        if max_steps is not None and not is_count(max_steps):
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        scs = _as_scenarios(scenarios, batch)
        self.scenarios = scs
        self.controller = ControllerConfig() if controller is None else controller
        self.estimator = EstimatorConfig() if estimator is None else estimator
        if not isinstance(self.controller, ControllerConfig):
            raise TypeError("controller must be a ControllerConfig")
        if not isinstance(self.estimator, EstimatorConfig):
            raise TypeError("estimator must be an EstimatorConfig")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
        self.mode = mode
        self.metrics_config = MetricsConfig() if metrics is None else metrics
        sc0 = scs[0]
        self.graph = sc0.graph
        self.dt = sc0.dt
        self.n_b = len(scs)
        self.n_auv = sc0.n_auv
        n = self.n_auv
        edges = self.graph.edges
        self.n_edges = len(edges)
        self.edge_recv = np.array([i - 1 for i, _ in edges], dtype=np.int64)
        self.edge_send = np.array([j - 1 for _, j in edges], dtype=np.int64)
        link_edges = [e for e, (_, j) in enumerate(edges) if j != 0]
        self.link_edges = link_edges
        self.edge_link = np.full(self.n_edges, -1, dtype=np.int64)
        for lk, e in enumerate(link_edges):
            self.edge_link[e] = lk
        self.link_recv = self.edge_recv[link_edges].copy()
        self.link_send = self.edge_send[link_edges].copy()
        self.n_links = len(link_edges)
        order = np.argsort(self.edge_recv, kind="stable")
        self.auv_edges = order.astype(np.int64)
        self.auv_ptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(self.auv_ptr, self.edge_recv + 1, 1)
        self.auv_ptr = np.cumsum(self.auv_ptr).astype(np.int64)

        # Packed per-formation parameters.
        b = self.n_b
        self.prm = np.stack([pack_params(list(s.vehicles)) for s in scs])
        self.act = np.stack([np.stack([a.to_array() for a in s.actuators]) for s in scs])
        links_rows, links_sigs = [], []
        for s in scs:
            cfgs = [s.links[e] for e in link_edges]
            rows, sigs = pack_links(cfgs, self.dt)
            links_rows.append(rows)
            links_sigs.append(sigs)
        self.lrow = np.stack(links_rows)
        self.lsig = _stack_ragged(links_sigs)
        self.dsig = _stack_ragged([s.disturbance.packed() for s in scs])
        self.dscale = np.array([s.disturbance.scale for s in scs])
        self.gm = np.stack([s.disturbance.gm_packed() for s in scs])
        self.osig = _stack_ragged(
            [np.stack([o.packed(_max_terms(s.offsets)) for o in s.offsets]) for s in scs]
        )
        self.leadsig = _stack_ragged([s.leader.packed() for s in scs])
        horizon_steps = max(s.n_steps for s in scs) if max_steps is None else int(max_steps)
        self.max_steps = horizon_steps
        self._tabulate(scs, horizon_steps)
        n_f = max([len(s.faults) for s in scs] + [1])
        self.faults = np.stack([_pack_faults(s, n_f) for s in scs])
        self.ctl = self.controller.to_array()
        self.est = self.estimator.to_array()
        self.mpar = self.metrics_config.to_array(min(s.horizon for s in scs))

        # Buffers sized from the delay bounds.
        max_delay = float(self.lrow[:, :, L_MAXDELAY].max()) if self.n_links else 0.0
        # delay spikes lengthen packets' flight: size the queues for them
        spikes = [f.value for s in scs for f in s.faults if f.kind == "delay_spike"]
        max_delay += max(spikes, default=0.0)
        if buffer_delay is not None:
            if not (math.isfinite(buffer_delay) and buffer_delay >= max_delay):
                raise ValueError(
                    f"buffer_delay must be >= the scenarios' largest delay bound {max_delay:.3g} s"
                )
            max_delay = float(buffer_delay)
        min_period = int(self.lrow[:, :, L_PERIOD].min()) if self.n_links else 1
        self.max_delay, self.min_period = max_delay, min_period
        self.queue_size = int(math.ceil(max_delay / (self.dt * min_period))) + 3
        span_pts = self.estimator.order + 2
        if self.estimator.order_selection == "aic":
            span_pts += self.estimator.aic_window
        span = max_delay * span_pts / self.estimator.steps
        self.history_size = int(math.ceil(span / self.estimator.spacing)) + 8
        need = (
            8.0 * len(scs) * max(1, self.n_links) * N_STATE * (self.queue_size + self.history_size)
        )
        if need > MAX_BUFFER_BYTES:
            raise ScenarioError(
                f"link buffers would need {need / 2**30:.3g} GiB: a delay bound of "
                f"{max_delay:.4g} s at dt = {self.dt:.4g} s (message period {min_period} steps) "
                f"for {len(scs)} formations x {self.n_links} links; shorten the delays (or "
                "max_delay), lengthen dt or the message period, or use fewer formations"
            )
        p = self.estimator.order
        nl = self.n_links
        # the mutable state: every array of the groups of auv_formation_env.state, under its
        # field name (the same array objects as the groups')
        sizes = Sizes(B=b, N=n, L=nl, E=self.n_edges, Q=self.queue_size, R=self.history_size, P=p)
        self.state_groups = {name: cls.zeros(sizes) for name, cls in STATE_GROUPS.items()}
        for group in self.state_groups.values():
            for name in group.names():
                setattr(self, name, getattr(group, name))
        self._no_rec = Records.empty(b, 0, n, nl)
        n_aic = p + 1 + self.estimator.aic_window if self.estimator.order_selection == "aic" else 1
        nf, ni = scratch_size(n, nl, self.n_edges, p, n_aic, self.estimator.steps)
        self.work_f = np.zeros((b, nf))  # the kernel's scratch, per formation
        self.work_i = np.zeros((b, ni), dtype=np.int64)
        self.kb = np.zeros(b, dtype=np.int64)
        self._all = np.ones(b, dtype=np.bool_)
        self.seeds = np.zeros(b, dtype=np.int64)
        self.keys = np.zeros(b, dtype=np.uint64)
        # The kernel's array groups, taken by name once: every array of the state is created
        # above and only ever changed in place (tests/test_core.py checks that the groups still
        # hold the attributes after resets, set_scenario and steps).
        self._take_groups()
        self._body: int | None = None  # step_formation's entry point (on first call)
        self._held: Held | None = None  # the groups but run and rec, held (on first call)
        self._held_no_rec: Held | None = None  # the empty rec group, held
        self.reset(seeds)

    def __getstate__(self) -> dict:
        # the entry point and the held groups belong to this process; the groups are retaken
        state = dict(self.__dict__)
        for k in ("_body", "_held", "_held_no_rec", "_groups", "_groups_no_rec"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._take_groups()
        self._body, self._held, self._held_no_rec = None, None, None

    # ---------------------------------------------------------------------------- set-up

    def _tabulate(self, scs: list[Scenario], n_steps: int) -> None:
        n = self.n_auv
        needs = (
            any(not s.leader.is_harmonic for s in scs)
            or any(not o.is_harmonic for s in scs for o in s.offsets)
            or any(s.disturbance.function is not None for s in scs)
        )
        if needs and n_steps > 50_000_000:
            raise ScenarioError(
                f"user-function signals are tabulated on the step grid; {n_steps} steps is too many"
            )
        times = np.arange(n_steps + 1) * self.dt if needs else np.zeros(0)
        self.lead_tab = np.zeros((0, 6))
        self.off_tab = np.zeros((0, self.n_edges, 6))
        self.dist_tab = np.zeros((0, n, 5))
        if any(not s.leader.is_harmonic for s in scs):
            tr = _shared_function([s.leader for s in scs], "leader")
            self.lead_tab = np.array([np.concatenate(tr(t)) for t in times])
        if any(not o.is_harmonic for s in scs for o in s.offsets):
            offs = [
                _shared_function([s.offsets[e] for s in scs], f"offset {e}")
                for e in range(self.n_edges)
            ]
            self.off_tab = np.array([[np.concatenate(o(t)) for o in offs] for t in times])
        if any(s.disturbance.function is not None for s in scs):
            fn = _shared_function([s.disturbance.function for s in scs], "disturbance function")
            tab = np.zeros((times.size, n, 5))
            for r, t in enumerate(times):
                v = np.asarray(fn(t), dtype=float)
                try:
                    tab[r] = np.broadcast_to(v, (n, 5))
                except ValueError as exc:
                    raise ScenarioError(
                        f"disturbance function must return (5,) or ({n}, 5), got {v.shape}"
                    ) from exc
            if not np.all(np.isfinite(tab)):
                raise ScenarioError("disturbance function returned NaN or inf")
            self.dist_tab = tab
        for name in ("lead_tab", "off_tab"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ScenarioError(f"a user trajectory function returned NaN or inf ({name})")

    def reset(
        self,
        seeds: Sequence[int] | np.ndarray | None = None,
        initial_states: np.ndarray | None = None,
        only: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Restart formations at ``t = 0`` (all, or those in ``only``; the others go on).

        Args:
            seeds: one integer seed per restarted formation; default ``scenario.seed + b``.
            initial_states: ``(M, N, 10)`` initial states of the ``M`` restarted formations
                (default: their scenarios').
            only: indices ``(M,)`` or a boolean mask ``(B,)`` of the formations to restart.
        """
        b, n = self.n_b, self.n_auv
        if only is None:
            sel = np.arange(b)
        else:
            only = np.asarray(only)
            sel = np.flatnonzero(only) if only.dtype == np.bool_ else only.astype(np.int64)
            if only.dtype == np.bool_ and only.shape != (b,):
                raise ValueError(f"only: a boolean mask must have shape ({b},)")
            if sel.size and (sel.min() < 0 or sel.max() >= b):
                raise ValueError(f"only: formation indices must be in 0..{b - 1}")
        m = sel.size
        if seeds is None:
            seeds = [self.scenarios[i].seed + int(i) for i in sel]
        seeds = np.atleast_1d(np.asarray(seeds))
        if (
            seeds.shape != (m,)
            or not np.issubdtype(seeds.dtype, np.integer)
            or not all(is_seed(int(v)) for v in seeds)
        ):
            raise ValueError(
                f"seeds must be {m} integers >= 0 and < 2**62 (one per restarted formation), "
                f"got {seeds!r}"
            )
        self.seeds[sel] = seeds.astype(np.int64)
        self.keys[sel] = formation_keys(seeds)
        if initial_states is None:
            x0 = np.stack([self.scenarios[i].initial_state() for i in sel])
        else:
            x0 = np.asarray(initial_states, dtype=float)
            if x0.shape != (m, n, N_STATE):
                raise ValueError(f"initial_states must be ({m}, {n}, 10), got {x0.shape}")
            if not np.all(np.isfinite(x0)):
                raise ValueError("initial_states contains NaN or inf")
            if np.any(np.abs(x0[..., IX_THETA]) >= 0.5 * math.pi - 1e-6):
                raise ValueError("initial_states: pitch must be inside (-pi/2, pi/2) [rad]")
        self.x[sel] = x0
        self.x0[sel] = x0
        for group in self.state_groups.values():
            group.clear(sel)  # each array's reset value (auv_formation_env.state)
        # "last time outside the band": -dt means never (settling time 0)
        self.acc[sel, :, A_LASTV : A_LASTV + 3] = -self.dt
        self.lacc[sel, :, LK_SETP] = -self.dt
        self.lacc[sel, :, LK_SETV] = -self.dt
        self._fill_history(sel)
        self.beta[sel] = self.estimator.prior_coefficients()
        self.p_sel[sel] = self.estimator.order
        # Gauss-Markov currents start in their stationary distribution.
        for bb in sel:
            sigma = self.gm[bb, GM_SIGMA : GM_SIGMA + 5]
            if np.any(sigma > 0):
                rng = np.random.default_rng(np.random.SeedSequence([int(self.seeds[bb]), 7]))
                self.gm_state[bb] = rng.standard_normal((n, 5)) * sigma
        self.kb[sel] = 0
        mask = np.zeros(b, dtype=np.bool_)
        mask[sel] = True
        self._call(1, prepare=True, records=None, active=mask)

    def set_scenario(self, b: int, scenario: Scenario) -> None:
        """Give formation ``b`` another scenario (same graph and ``dt``; delays within the
        buffers' bound; harmonic signals only); it takes effect at its next :meth:`reset`."""
        if not 0 <= b < self.n_b:
            raise IndexError(f"formation index {b} outside the batch of {self.n_b}")
        if not isinstance(scenario, Scenario):
            raise ScenarioError("set_scenario needs a Scenario")
        if scenario.graph != self.graph or scenario.dt != self.dt:
            raise ScenarioError("set_scenario: the graph and dt must stay those of the batch")
        if (
            not scenario.leader.is_harmonic
            or any(not o.is_harmonic for o in scenario.offsets)
            or scenario.disturbance.function is not None
        ):
            raise ScenarioError("set_scenario: user functions cannot be swapped in per formation")
        cfgs = [scenario.links[e] for e in self.link_edges]
        rows, sigs = pack_links(cfgs, self.dt)
        if rows.size and rows[:, L_MAXDELAY].max() > self.max_delay + 1e-12:
            raise ScenarioError(
                f"set_scenario: a delay bound of {rows[:, L_MAXDELAY].max():.3g} s exceeds the "
                "buffers' "
                f"{self.max_delay:.3g} s (build the Simulation with max_delay=...)"
            )
        if rows.size and rows[:, L_PERIOD].min() < self.min_period:
            raise ScenarioError("set_scenario: a message period is shorter than the buffers allow")
        packed = {
            "lsig": sigs,
            "dsig": scenario.disturbance.packed(),
            "osig": np.stack([o.packed(_max_terms(scenario.offsets)) for o in scenario.offsets]),
            "leadsig": scenario.leader.packed(),
        }
        for name, arr in packed.items():
            dest = getattr(self, name)
            if arr.shape[-1] > dest.shape[-1]:
                raise ScenarioError(
                    f"set_scenario: more harmonic terms than the batch was built with ({name})"
                )
            dest[b] = 0.0
            dest[b, ..., : arr.shape[-1]] = arr
        if len(scenario.faults) > self.faults.shape[1]:
            raise ScenarioError("set_scenario: more faults than the batch was built with")
        self.faults[b] = _pack_faults(scenario, self.faults.shape[1])
        self.prm[b] = pack_params(list(scenario.vehicles))
        self.act[b] = np.stack([a.to_array() for a in scenario.actuators])
        self.lrow[b] = rows
        self.dscale[b] = scenario.disturbance.scale
        self.gm[b] = scenario.disturbance.gm_packed()
        self.scenarios[b] = scenario

    def _fill_history(self, sel: np.ndarray) -> None:
        """Pre-start history: the senders rested at their initial states, newest ``tau(0)`` old."""
        rs, sp = self.history_size, self.estimator.spacing
        sel = np.asarray(sel, dtype=np.int64)
        tau0 = np.empty((sel.size, self.n_links))  # the delay at t = 0 (communication.py)
        prestart_delays(self.lrow, self.lsig, self.x0, self.link_recv, self.link_send, sel, tau0)
        x0_send = self.x0[sel][:, self.link_send]  # (M, L, 10)
        self.r_send[sel] = -tau0[:, :, None] - sp * np.arange(rs - 1, -1, -1)
        self.r_state[sel] = x0_send[:, :, None, :]
        self.n_send[sel] = -tau0
        self.n_state[sel] = x0_send
        self.r_newest[sel] = rs - 1
        self.r_n[sel] = rs

    # ---------------------------------------------------------------------------- stepping

    def _call(
        self,
        n_iter: int,
        prepare: bool,
        records: Records | None,
        record_every: int = 1,
        active: np.ndarray | None = None,
    ):
        rec = self._no_rec if records is None else records
        act = self._all if active is None else active
        run = _run_group(
            kb=self.kb,
            active=act,
            n_iter=n_iter,
            prepare=prepare,
            dt=self.dt,
            mode=MODES[self.mode],
            rec_every=record_every,
        )
        # every array is taken by its name (KERNEL_GROUPS): the call cannot misplace one
        batch = self.n_b if active is None else int(np.count_nonzero(act))
        if self._body is None:
            self._held = hold(self._groups)
            self._held_no_rec = hold(_GET_REC(self._no_rec))
            self._body = _body_address(
                self._kernel_groups(run, self._no_rec), self._held, self._held_no_rec
            )
        # every call of an env: nothing to hold anew; records: their arrays held once per call
        held_rec = self._held_no_rec if rec is self._no_rec else hold(_GET_REC(rec))
        call_kernel(_kernel, (self._body, self._held, held_rec, run), self.n_b, batch)

    def _take_groups(self) -> None:
        """Take the kernel's array groups by name (once: the arrays change in place only)."""
        self._groups = tuple(get(self) for get in _GET.values())
        named = dict(zip(_GET, self._groups, strict=True), run=(), rec=_GET_REC(self._no_rec))
        self._groups_no_rec = tuple(named[g] for g in KERNEL_GROUPS)  # every call of an env

    def _kernel_groups(self, run: tuple, rec: Records) -> tuple:
        """The body's argument: the :data:`KERNEL_GROUPS` in their order."""
        if rec is self._no_rec:
            return (run, *self._groups_no_rec[1:])
        named = dict(zip(_GET, self._groups, strict=True), run=run, rec=_GET_REC(rec))
        return tuple(named[g] for g in KERNEL_GROUPS)

    def advance(
        self,
        n_steps: int = 1,
        action: np.ndarray | None = None,
        records: Records | None = None,
        record_every: int = 1,
    ) -> None:
        """Advance every formation ``n_steps`` steps of ``dt``.

        Args:
            n_steps: number of steps, >= 1.
            action: ``(B, N, 3)`` [N, N m, N m], held over the steps: added to the reference
                command (``mode="residual"``) or used as the command (``"direct"``); ignored in
                ``"reference"`` mode. ``None`` is zero.
            records: optional :class:`Records` to write (indexed by ``k // record_every``).
            record_every: record stride in steps.
        """
        if not is_count(n_steps):
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        if not is_count(record_every):
            raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
        if action is None:
            self.u_ext[...] = 0.0
        else:
            a = np.asarray(action, dtype=float)
            if a.shape != self.u_ext.shape:
                raise ValueError(f"action must have shape {self.u_ext.shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError("action contains NaN or inf")
            self.u_ext[...] = a
        self._call(int(n_steps), prepare=False, records=records, record_every=record_every)

    def advance_with_u_ext(self, n_steps: int) -> None:
        """Advance every formation ``n_steps`` steps of ``dt`` with the external input as it
        stands in ``u_ext (B, N, 3)`` [N, N m, N m] (the envs write it in place, checked, before
        each control period; :meth:`advance` takes the input as an argument instead)."""
        if not is_count(n_steps):
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        self._call(int(n_steps), prepare=False, records=None)

    def check(self) -> None:
        """Raise ``FloatingPointError`` naming the formations whose state became non-finite."""
        bad = np.flatnonzero(self.status >= 0)
        if bad.size:
            where = ", ".join(
                f"formation {b} at t = {self.status[b] * self.dt:.2f} s" for b in bad[:5]
            )
            raise FloatingPointError(
                f"the simulation diverged (non-finite state or pitch at +-90 deg): {where}; "
                "those formations are frozen"
            )

    def run(
        self,
        n_steps: int | None = None,
        record_every: int = 1,
        progress: bool = False,
        chunk: int = 1000,
    ) -> Records:
        """Reset-free run from the current step to ``n_steps`` (default: the horizon), recording.

        Returns:
            :class:`Records` of every ``record_every``-th step from ``t = 0`` (records before
            the current step are zero when the run does not start at ``t = 0``).
        """
        if n_steps is not None and not is_count(n_steps):
            raise ValueError(f"n_steps must be an integer >= 1 or None, got {n_steps!r}")
        if not is_count(record_every):
            raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
        total = self.max_steps if n_steps is None else int(n_steps)
        n_rec = total // record_every + 1
        rec = Records.empty(self.n_b, n_rec, self.n_auv, self.n_links)
        # Phase A of the current step was recorded at reset; record it now.
        self._record_current(rec, record_every)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total - self.k, unit="step", desc="simulate", leave=False)
        while self.k < total:
            m = min(chunk, total - self.k)
            k0 = self.k
            self._call(m, prepare=False, records=rec, record_every=record_every)
            if self.k == k0 and np.all(self.status < 0):
                raise RuntimeError("the kernel stepped no formation (an internal error)")
            if bar is not None:
                bar.update(m)
            if np.any(self.status >= 0):
                break
        if bar is not None:
            bar.close()
        self.check()
        return rec

    def _record_current(self, rec: Records, every: int) -> None:
        if self.k % every:
            return
        r = self.k // every
        if r >= rec.t.size:
            return
        rec.t[r] = self.k * self.dt
        rec.state[:, r] = self.x
        rec.error[:, r] = self.o_err
        rec.seen[:, r] = self.o_seen
        rec.upper[:, r] = self.o_fun[..., UP]
        rec.lower[:, r] = self.o_fun[..., LO]
        rec.w1[:, r] = self.o_w1
        rec.zeta[:, r] = self.o_zeta[..., OZ_ZETA : OZ_ZETA + 3]
        rec.zeta0[:, r] = self.o_zeta[..., OZ_ZETA0 : OZ_ZETA0 + 3]
        truth = self.x[:, self.link_send] if self.n_links else np.zeros((self.n_b, 0, N_STATE))
        rec.pred_error[:, r] = self.o_est - truth
        rec.age[:, r] = self.o_age

    # ---------------------------------------------------------------------------- views

    @property
    def k(self) -> int:
        """Step index of formation 0 (all formations share it unless some were reset alone)."""
        return int(self.kb[0])

    @property
    def t(self) -> float:
        """Current time [s] of formation 0 (see :attr:`times` for each formation's)."""
        return self.k * self.dt

    @property
    def times(self) -> np.ndarray:
        """Current time of each formation ``(B,)`` [s]."""
        return self.kb * self.dt

    @property
    def state(self) -> np.ndarray:
        """True states ``(B, N, 10)`` (a view)."""
        return self.x


def _pack_faults(sc: Scenario, width: int) -> np.ndarray:
    try:
        return pack_faults(sc.faults, sc.graph.edges, sc.n_auv, width)
    except ValueError as exc:
        raise ScenarioError(f"scenario key 'faults': {exc}") from exc


def _max_terms(trajs) -> int:
    return max((h.n_terms for tr in trajs if tr.axes is not None for h in tr.axes), default=0)


def _stack_ragged(arrays: list[np.ndarray]) -> np.ndarray:
    """Stack packed signal arrays whose last dimension (``2 + 3K``) may differ (zero-padded)."""
    width = max(a.shape[-1] for a in arrays)
    out = np.zeros((len(arrays),) + arrays[0].shape[:-1] + (width,))
    for idx, a in enumerate(arrays):
        out[idx, ..., : a.shape[-1]] = a
    return out
