"""The compiled kernel of the simulation: the body that steps one formation, its driver, and
the argument groups they share with :class:`~auv_formation_env.core.Simulation`.

One step at ``t_k = k dt`` has two phases.

A. *Sense and decide at* ``t_k``: every link whose period divides ``k`` sends the sender's state
   ``x_j(t_k)`` (unless the packet is lost); packets whose arrival time is ``<= t_k`` are
   delivered (in send order: an acoustic modem is a FIFO channel, a packet never overtakes an
   earlier one); each receiver's estimator gives ``Phi_hat_j(t_k)``; the controllers compute the
   reference command ``u_ref(t_k)``; true formation errors feed the metrics and the recorder.
B. *Act over* ``[t_k, t_k+1)``: the command (``u_ref``, ``u_ref + residual`` or a direct action)
   goes through the actuator model; the vehicles advance one RK4 step with the input and the
   disturbance held (zero-order hold).

``prepare`` runs phase A alone at the current step (a reset); otherwise the body runs ``n_iter``
times B, then A at the new time, so the outputs always describe the current instant.
"""

from __future__ import annotations

import math
from dataclasses import fields
from operator import attrgetter

import numba as nb
import numpy as np

from .actuators import ACT_ALPHA, apply_kernel
from .communication import (
    LINK_KEY,
    deliver,
    prestart,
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
from .disturbances import current, force, gm_coefficients, gm_step
from .dynamics import IX_PSI, IX_THETA, N_STATE, pose_trig, rk4_inplace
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
    estimate_link,
)
from .faults import actuator_faults
from .formation import TR_POS, TR_VEL, error, references
from .kernel_options import (
    KERNEL_FP,
    Held,
    borrow,
    call_address,
    carve,
    entry_address,
    fetch_add,
)
from .layout import (
    A_REC,
    M_BAND_POS,
    M_BAND_VEL,
    M_SETTLE_BAND,
    M_STEADY_FROM,
)
from .metrics import (
    accumulate,
    accumulate_inputs,
    accumulate_link,
)
from .state import ControlState, EstimatorState, LinkState, Outputs, Plant, Records
from .threads import announce_compile, announce_done

#: Action modes: how an external action combines with the reference command (name -> kernel
#: code; the one table, :data:`auv_formation_env.env_core.ACTION_MODES` is this dict).
MODES = {"reference": 0, "residual": 1, "direct": 2}
MODE_REFERENCE, MODE_RESIDUAL, MODE_DIRECT = MODES["reference"], MODES["residual"], MODES["direct"]

#: Largest memory the link buffers of one Simulation may take [bytes].
MAX_BUFFER_BYTES = 4 * 2**30

#: ``Simulation.o_zeta (B, N, 6)``: zeta (25), then zeta_0 used by the control law.
OZ_ZETA, OZ_ZETA0 = 0, 3


# --------------------------------------------------------------------------------------------
# Compiled kernel
# --------------------------------------------------------------------------------------------


def _run_group(
    step_index: np.ndarray,
    active: np.ndarray,
    n_iter: int,
    prepare: bool,
    dt: float,
    mode: int,
    rec_every: int,
) -> tuple:
    """The kernel's ``run`` group (call it with keywords): each formation's step index
    ``step_index (B,)`` int64 (advanced in place), the formations to step ``active (B,)`` bool, the
    steps per formation ``n_iter`` (B then A; with ``prepare``, phase A once at the current
    step, a reset), the step ``dt`` [s], the :data:`MODES` code ``mode`` and the record stride
    ``rec_every`` [steps]. A plain tuple: a namedtuple costs 1.2 us per call."""
    return (step_index, active, n_iter, prepare, dt, mode, rec_every)


#: The kernel's argument groups: each is a plain tuple of these attributes of the Simulation
#: (of :class:`Records` for ``rec``), unpacked by position at the top of :func:`_kernel`
#: (tests/test_core.py ties every unpacked name to its field). Plain tuples, not namedtuples:
#: numba 0.68 drops writes to arrays reached through a namedtuple field, or through a tuple
#: unpacking ``a, b, ... = group``, in a parallel function (its dead-code elimination does not
#: see them alias the arguments), and types a namedtuple argument in Python, which doubles the
#: call's overhead. Only ``name = group[k]`` keeps the alias. The numba issue is #7135
#: (writes into the parts of a tuple rebuilt inside a parfor taken for dead), with its fix
#: open as PR #7167: once that is merged, and since issue 29 the body has no ``prange``, a
#: tuple unpacking may replace the indexing (the digests of benchmarks/carve_gate.py tell).
KERNEL_GROUPS = {
    "run": ("step_index", "active", "n_iter", "prepare", "dt", "mode", "rec_every"),
    "topology": (
        "edge_recv", "edge_send", "edge_link", "auv_ptr", "auv_edges", "link_recv", "link_send",
    ),
    "params": (
        "prm", "act", "lrow", "lsig", "dsig", "dscale", "gm", "osig", "leadsig", "keys", "faults",
        "lead_tab", "off_tab", "dist_tab", "ctl", "est", "mpar",
    ),
    "plant": Plant.names(),
    "control": ControlState.names(),
    "links": LinkState.names(),
    "estimator": EstimatorState.names(),
    "outputs": Outputs.names(),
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
    topology = groups[1]
    params = groups[2]
    plant = groups[3]
    control = groups[4]
    links = groups[5]
    estimator = groups[6]
    outputs = groups[7]
    rec = groups[8]
    scratch = groups[9]
    step_index = borrow(run[0])
    n_iter = run[2]
    prepare = run[3]
    dt = run[4]
    mode = run[5]
    rec_every = run[6]
    edge_send = borrow(topology[1])
    edge_link = borrow(topology[2])
    auv_ptr = borrow(topology[3])
    auv_edges = borrow(topology[4])
    link_recv = borrow(topology[5])
    link_send = borrow(topology[6])
    prm = borrow(params[0])
    act = borrow(params[1])
    lrow = borrow(params[2])
    lsig = borrow(params[3])
    dsig = borrow(params[4])
    dscale = borrow(params[5])
    gm = borrow(params[6])
    osig = borrow(params[7])
    leadsig = borrow(params[8])
    keys = borrow(params[9])
    faults = borrow(params[10])
    lead_tab = borrow(params[11])
    off_tab = borrow(params[12])
    dist_tab = borrow(params[13])
    ctl = borrow(params[14])
    est = borrow(params[15])
    mpar = borrow(params[16])
    x = borrow(plant[0])
    x0 = borrow(plant[1])
    u_ext = borrow(plant[2])
    gm_state = borrow(plant[3])
    status = borrow(plant[4])
    u_ref = borrow(control[0])
    g0 = borrow(control[1])
    g0_scored = borrow(control[2])
    zeta0 = borrow(control[3])
    zeta1 = borrow(control[4])
    fresh = borrow(control[5])
    recovered_at = borrow(control[6])
    aw = borrow(control[7])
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
    newest_state = borrow(links[11])
    newest_send = borrow(links[12])
    beta = borrow(estimator[0])
    qbeta = borrow(estimator[1])
    p_sel = borrow(estimator[2])
    o_err = borrow(outputs[0])
    o_seen = borrow(outputs[1])
    o_fun = borrow(outputs[2])
    o_w1 = borrow(outputs[3])
    o_zeta = borrow(outputs[4])
    o_est = borrow(outputs[5])
    o_age = borrow(outputs[6])
    o_rel = borrow(outputs[7])
    o_cmd = borrow(outputs[8])
    o_app = borrow(outputs[9])
    acc = borrow(outputs[10])
    lacc = borrow(outputs[11])
    facc = borrow(outputs[12])
    o_lead = borrow(outputs[13])
    o_off = borrow(outputs[14])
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
    funnel_t, o = carve(wf, o, (n_auv,))  # funnel times
    funnel_ex, o = carve(wf, o, (n_auv,))  # their exp(-decay t)
    gate, o = carve(wf, o, (n_auv,))  # feedback gates
    law_scratch, o = carve(wf, o, (CS_SIZE * n_auv,))
    gf, o = carve(wf, o, (p_ord + 2,))
    work, o = carve(wf, o, (2 * p_ord + 2,))
    aic_float, o = carve(wf, o, (n_aic,))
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
    aic_int, oi = carve(wi, oi, (n_aic,))
    hkey, oi = carve(wi, oi, (n_links,))
    if o != wf.shape[0] or oi != wi.shape[0]:  # never write outside the buffers
        raise ValueError("the work buffers are not sized by scratch_size")
    hkey[:] = -1
    for i in range(n_auv):
        _trig(x, b, i, trg)
    gm_on, phi_gm, kick = gm_coefficients(gm, b, dt)
    aw_on, ed_aw = antiwindup_coefficients(ctl, dt)
    k = step_index[b]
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
        if mode == MODE_DIRECT:  # the references now, for on-board views (onboard.py)
            for c in range(3):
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
                r_send, r_newest, r_n, newest_state, newest_send, lacc,
            ):  # fmt: skip
                hkey[lk] = -1
            prestart(b, lk, t, dt, ir, j, x0, lrow, lsig, newest_send)
            age = t - newest_send[b, lk]
            estimate_link(
                est, b, lk, j, t, dt_adapt, aic_now, age, x, trg, newest_state, r_state, r_send,
                r_newest, r_n, beta, qbeta, p_sel, phi, etrig, htrig, hkey, g, gi, gf, work, ga,
                aic_int, aic_float, vpath,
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
            funnel_t[i] = funnel_time(
                ctl, oracle, fresh, b, i, t, auv_ptr, auv_edges, edge_link, r_send, r_newest
            )
            # the funnel's exp, once for the AUVs that share a funnel time
            if i > 0 and funnel_t[i] == funnel_t[i - 1]:
                funnel_ex[i] = funnel_ex[i - 1]
            else:
                funnel_ex[i] = math.exp(-decay * funnel_t[i])
            gate[i] = feedback_gate(ctl, fresh, b, i)
            control_begin(
                ctl, x, prm, b, i, trg[i, 0], trg[i, 1], trg[i, 2], trg[i, 3], e_seen, ff,
                float(auv_ptr[i + 1] - auv_ptr[i]), funnel_ex[i], g0, zeta0, zeta1, k == 0, gate[i],
                info, law_scratch, funnel_t[i], recovered_at, aw,
            )  # fmt: skip
            acc[b, i, A_REC] += info[i, INFO_REC]
        levant_steps(ctl, zeta0, zeta1, b, n_auv, law_scratch, dt)  # all AUVs side by side
        for i in range(n_auv):
            for c in range(3):
                alpha[c] = act[b, i, ACT_ALPHA + c]  # eq. (9); mu E = 1 with the paper's
            control_finish(
                ctl, x, prm, b, i, trg[i, 0], trg[i, 1], trg[i, 2], trg[i, 3], alpha,
                float(auv_ptr[i + 1] - auv_ptr[i]), gate[i], ukern, info, law_scratch,
            )  # fmt: skip
            # the metrics' funnel: from the true initial error's sign (the controller's at
            # t = 0, where every estimate equals the truth)
            if k == 0:
                funnel_sides(ctl, e_true, i, g0_scored, b, i)
            for c in range(3):
                up, _ = funnel_bound(g0_scored[b, i, c, UP], g_inf, decay, funnel_ex[i])
                lo, _ = funnel_bound(g0_scored[b, i, c, LO], g_inf, decay, funnel_ex[i])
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
    step_index[b] = k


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
