"""Estimators of the neighbours' current states from delayed messages (Section 3).

Every AUV ``i`` keeps, per incoming link ``(i, j)``, the messages of ``j`` that have arrived: each
carries its send time ``s`` and ``Phi_j(s) = [eta_j; nu_j]`` (10 components). An estimator turns
that history into ``Phi_hat_j(t)``, the estimate of the neighbour's state now. Four are offered,
behind one interface, for ablations:

``rsiop``
    The paper's real-time state information online predictor, eqs. (10)-(18): per component an
    AR(p) model over the received history resampled on the grid ``sigma = a / n`` (``a`` the age of
    the newest sample, the paper's ``tau``), coefficients adapted by the gradient law (12)-(13),
    then ``n`` recursive one-step forecasts carry the newest sample to the present.
``delayed``
    The newest received sample as is.
``dead-reckoning``
    Constant-velocity extrapolation of the newest sample: ``eta + J(eta) nu * a``, ``nu`` held.
``oracle``
    The true current state: an upper bound that no real vehicle has.

Conditioning (docs/model.md, RSIOP predictor): raw positions reach 100 m, so the AR model is
fitted on the *increments* ``D_m = Phi(s - (m-1) sigma) - Phi(s - m sigma)`` of the resampled
window and the gradient law is normalised by the regressor energy,

.. math::

    \\dot{\\hat\\beta} = Q, \\qquad
    \\dot Q = -c_1 Q + c_2 \\frac{\\phi (D_1 - \\phi^T \\hat\\beta)}{\\delta + \\phi^T \\phi},
    \\qquad \\phi = [D_2, \\dots, D_{p+1}]^T,

which makes the adaptation scale-free (the same for metres, radians and m/s) and keeps its
discrete update stable at any step (the normalised gain is at most ``c2``). On increments, the
coefficients of a smooth signal hardly depend on ``sigma`` (``[1, 0, ...]`` is constant velocity,
``[2, -1, 0, ...]`` constant acceleration), which is what lets one model serve a grid that
stretches as the delay varies.

Forecast guard (the issue's "an AR fit whose roots leave the unit circle explodes"): a forecast
increment may not exceed ``guard`` times the largest measured increment of the window (plus a
floor), and coefficients that leave ``|beta_m| <= beta_max`` or turn non-finite are reset to the
prior. So the n-step forecast can grow at most linearly in the horizon, never geometrically.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np

from .checks import is_count, is_nonnegative, is_positive
from .dynamics import (
    IX_PSI,
    IX_Q,
    IX_R,
    IX_THETA,
    IX_U,
    IX_V,
    IX_W,
    IX_X,
    IX_Y,
    IX_Z,
    N_STATE,
    cis,
    pose_trig,
    position_rate,
    rotate_by,
)
from .kernel_options import KERNEL_FP
from .layout import PackedRow

__all__ = [
    "EstimatorConfig",
    "ESTIMATOR_ROW",
    "KINDS",
    "aic_order",
    "rsiop_forecast",
    "estimate_link",
]

#: Estimator names and their kernel codes.
KINDS = {"oracle": 0, "delayed": 1, "dead-reckoning": 2, "rsiop": 3}
EK_ORACLE, EK_DELAYED = KINDS["oracle"], KINDS["delayed"]
EK_DEAD_RECKONING, EK_RSIOP = KINDS["dead-reckoning"], KINDS["rsiop"]
MAX_ORDER = 8

#: Packed :class:`EstimatorConfig` ``Simulation.est (N_EST,)`` (:meth:`EstimatorConfig.to_array`;
#: the attributes of the same names document each field).
ESTIMATOR_ROW = PackedRow(
    "est",
    [
        ("kind", 1, "code", "estimator (KINDS)"),
        ("order", 1, "-", "AR order p"),
        ("steps", 1, "-", "forecast steps n"),
        ("c1", 1, "-", "damping of the gradient law (13)"),
        ("c2", 1, "-", "gain of the gradient law (13)"),
        ("guard", 1, "-", "forecast guard: times the largest measured increment"),
        ("beta_max", 1, "-", "coefficients beyond it reset to the prior"),
        ("spacing", 1, "s", "least spacing of the received history's samples"),
        ("delta", 1, "increment^2", "regularisation of the normalised gradient law"),
        ("floor", 1, "increment", "absolute floor of the forecast guard"),
        ("prior", 1, "code", "initial coefficients (PRIORS)"),
        ("model", 1, "code", "RSIOP variant (MODELS)"),
        ("smooth", 1, "flag", "pair means of consecutive samples (1) or not (0)"),
        ("order_selection", 1, "code", "fixed or AIC order (ORDER_SELECTIONS)"),
        ("aic_window", 1, "-", "increments in the AIC fit"),
        ("aic_every", 1, "s", "AIC re-selection period"),
    ],
)
E_KIND = ESTIMATOR_ROW.offset("kind")
E_P = ESTIMATOR_ROW.offset("order")
E_N = ESTIMATOR_ROW.offset("steps")
E_C1 = ESTIMATOR_ROW.offset("c1")
E_C2 = ESTIMATOR_ROW.offset("c2")
E_GUARD = ESTIMATOR_ROW.offset("guard")
E_BMAX = ESTIMATOR_ROW.offset("beta_max")
E_SPACING = ESTIMATOR_ROW.offset("spacing")
E_DELTA = ESTIMATOR_ROW.offset("delta")
E_FLOOR = ESTIMATOR_ROW.offset("floor")
E_PRIOR = ESTIMATOR_ROW.offset("prior")
E_MODEL = ESTIMATOR_ROW.offset("model")
E_SMOOTH = ESTIMATOR_ROW.offset("smooth")
E_SEL = ESTIMATOR_ROW.offset("order_selection")
E_AICW = ESTIMATOR_ROW.offset("aic_window")
E_AICEVERY = ESTIMATOR_ROW.offset("aic_every")
N_EST = ESTIMATOR_ROW.width

#: Prior coefficient sets and their kernel codes.
PRIORS = {"velocity": 0, "acceleration": 1, "hold": 2}
PR_VELOCITY, PR_ACCELERATION = PRIORS["velocity"], PRIORS["acceleration"]
#: RSIOP model variants and their kernel codes.
MODELS = {"components": 0, "kinematic": 1}
EM_COMPONENTS, EM_KINEMATIC = MODELS["components"], MODELS["kinematic"]
#: How the AR order is chosen, and the kernel codes.
ORDER_SELECTIONS = {"fixed": 0, "aic": 1}
OS_FIXED, OS_AIC = ORDER_SELECTIONS["fixed"], ORDER_SELECTIONS["aic"]


@dataclass(frozen=True)
class EstimatorConfig:
    """How each AUV estimates its neighbours' current states.

    Attributes:
        kind: ``"rsiop"`` (the paper's predictor), ``"delayed"``, ``"dead-reckoning"`` or
            ``"oracle"``.
        order: AR order ``p`` of the RSIOP, 1..8.
        steps: number of forecast steps ``n`` (the grid is ``sigma = age / n``), >= 1.
        c1: damping of the gradient law (13), ``0 < c1 < 1`` in the paper's analysis.
        c2: gain of the gradient law (13), > 0.
        guard: a forecast increment is at most ``guard`` times the largest measured increment
            of the window (plus ``floor``), > 0.
        beta_max: coefficients outside ``|beta_m| <= beta_max`` reset to the prior, > 0.
        spacing: minimum spacing [s] between the samples kept in the received history (the
            newest is always kept), > 0.
        delta: regularisation of the normalised gradient law, > 0 (squared increment units).
        floor: absolute floor of the forecast guard, >= 0.
        prior: initial coefficients: ``"hold"`` (zeros: increments vanish, the signal is held),
            ``"velocity"`` (``[1, 0, ...]``: the last increment repeats) or ``"acceleration"``
            (``[2, -1, 0, ...]``, needs ``order >= 2``).
        model: ``"kinematic"`` (default): the AR forecast runs on the five velocities ``nu`` and
            the pose ``eta`` is carried along the forecast by the kinematics (1),
            ``eta_dot = J(eta) nu``, so the estimate and its velocity stay consistent;
            ``"components"``: the paper's literal reading, one AR forecast per component of
            ``Phi`` (all 10).
        smooth: RSIOP's history holds the means of consecutive received samples at their mid
            times. An n-step trend forecast amplifies a sample's noise about ``1 + n sum beta``
            times, and the Levant differentiator's square-root law turns even micrometre ripple
            into input chatter; the pair mean removes the sender's period-2 ripple exactly.
        order_selection: ``"fixed"`` (default): every component uses ``order``; ``"aic"``: the
            paper's Akaike selection. Every ``aic_every`` seconds each link re-selects, per
            component, the order ``p in 1..order`` that minimises
            ``AIC(p) = M ln(RSS_p / M) + 2 p`` of a least-squares AR(p) fit to the newest
            ``aic_window`` increments of its resampled history (:func:`aic_order`); the
            gradient law then adapts the first ``p`` coefficients, the others are zero.
        aic_window: increments in the AIC fit, ``M``, >= 2 * order.
        aic_every: re-selection period [s], > 0.
    """

    kind: str = "rsiop"
    order: int = 2
    steps: int = 10
    c1: float = 0.8
    c2: float = 0.1
    guard: float = 10.0
    beta_max: float = 4.0
    spacing: float = 0.01
    delta: float = 1e-6
    floor: float = 1e-6
    prior: str = "hold"
    model: str = "kinematic"
    smooth: bool = True
    order_selection: str = "fixed"
    aic_window: int = 40
    aic_every: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"estimator 'kind' must be one of {sorted(KINDS)}, got {self.kind!r}")
        if not (is_count(self.order) and self.order <= MAX_ORDER):
            raise ValueError(
                f"estimator 'order' must be an integer 1..{MAX_ORDER}, got {self.order!r}"
            )
        if not is_count(self.steps):
            raise ValueError(f"estimator 'steps' must be an integer >= 1, got {self.steps!r}")
        for name in ("c1", "c2", "guard", "beta_max", "spacing", "delta"):
            v = getattr(self, name)
            if not is_positive(v):
                raise ValueError(f"estimator '{name}' must be a finite number > 0, got {v!r}")
        if not is_nonnegative(self.floor):
            raise ValueError(f"estimator 'floor' must be >= 0, got {self.floor!r}")
        if self.prior not in PRIORS:
            raise ValueError(
                f"estimator 'prior' must be one of {sorted(PRIORS)}, got {self.prior!r}"
            )
        if self.model not in MODELS:
            raise ValueError(
                f"estimator 'model' must be one of {sorted(MODELS)}, got {self.model!r}"
            )
        if self.order_selection not in ORDER_SELECTIONS:
            raise ValueError(
                f"estimator 'order_selection' must be one of {sorted(ORDER_SELECTIONS)}, "
                f"got {self.order_selection!r}"
            )
        if not is_count(self.aic_window, low=2 * int(self.order)):
            raise ValueError(
                f"estimator 'aic_window' must be an integer >= 2 * order = {2 * int(self.order)}, "
                f"got {self.aic_window!r}"
            )
        if not is_positive(self.aic_every):
            raise ValueError(f"estimator 'aic_every' must be > 0 [s], got {self.aic_every!r}")
        if self.prior == "acceleration" and int(self.order) < 2:
            raise ValueError("estimator prior 'acceleration' needs order >= 2")

    def to_array(self) -> np.ndarray:
        """Packed parameters ``(N_EST,)`` for the kernels (:data:`ESTIMATOR_ROW`)."""
        codes = {
            "kind": KINDS[self.kind],
            "prior": PRIORS[self.prior],
            "model": MODELS[self.model],
            "smooth": float(self.smooth),
            "order_selection": ORDER_SELECTIONS[self.order_selection],
        }
        return ESTIMATOR_ROW.pack(
            {
                name: codes[name] if name in codes else getattr(self, name)
                for name in ESTIMATOR_ROW.names
            }
        )

    def prior_coefficients(self) -> np.ndarray:
        """The initial AR coefficients ``(order,)``."""
        beta = np.zeros(int(self.order))
        if self.prior == "velocity":
            beta[0] = 1.0
        elif self.prior == "acceleration":
            beta[0], beta[1] = 2.0, -1.0
        return beta

    def to_dict(self) -> dict:
        """Plain dict (for JSON reports)."""
        return asdict(self)


@nb.njit(cache=True, inline="always")
def set_prior(beta: np.ndarray, qb: np.ndarray, b: int, l: int, c: int, p: int, est) -> None:
    """Reset the first ``p`` coefficients ``beta[b, l, c, :p]`` (of ``(B, L, 10, P)``) to the
    prior, ``Q = 0``. (Full arrays and indices, not views: a view costs two atomic reference
    count updates in the compiled loop.)"""
    for m in range(p):
        beta[b, l, c, m] = 0.0
        qb[b, l, c, m] = 0.0
    if est[E_PRIOR] == PR_VELOCITY:
        beta[b, l, c, 0] = 1.0
    elif est[E_PRIOR] == PR_ACCELERATION and p >= 2:
        beta[b, l, c, 0] = 2.0
        beta[b, l, c, 1] = -1.0


@nb.njit(cache=True, inline="always")
def _guard(d: float, lim: float) -> float:
    """A forecast increment clamped to ``[-lim, lim]`` (the forecast guard)."""
    if d > lim:
        return lim
    if d < -lim:
        return -lim
    return d


@nb.njit(cache=True, inline="always")
def rsiop_component(
    g: np.ndarray,
    beta: np.ndarray,
    qb: np.ndarray,
    b: int,
    l: int,
    c: int,
    p: int,
    est: np.ndarray,
    dt_adapt: float,
    work: np.ndarray,
    path: np.ndarray,
) -> float:
    """Adapt and forecast one component: link ``l`` of formation ``b``, state component ``c``.

    Args:
        g: resampled windows ``(10, >= p + 2)``: ``g[c, m] = Phi_c(s - m sigma)``, ``g[c, 0]``
            the newest.
        beta, qb: the AR coefficients and the transition state ``Q`` of eq. (12)-(13),
            ``(B, L, 10, P)``; the first ``p <= P`` of ``[b, l, c]`` are used and updated in
            place by one Euler step of length ``dt_adapt`` [s] (0 skips adaptation).
        est: packed :class:`EstimatorConfig`.
        work: scratch ``(>= 2p + 2,)``.
        path: output ``(10, >= n + 1)``: ``path[c, k]`` is the forecast ``k`` grid steps ahead.

    Returns:
        ``Phi_hat(s + n sigma)``, the forecast ``n`` grid steps ahead of the newest sample.
    """
    n = int(est[E_N])
    # Increments D_1..D_{p+1} (work[0..p]).
    dmax = 0.0
    for m in range(p + 1):
        d = g[c, m] - g[c, m + 1]
        work[m] = d
        if abs(d) > dmax:
            dmax = abs(d)
    if dt_adapt > 0.0:
        # Normalised gradient law (12)-(13) on increments.
        pred = 0.0
        norm = est[E_DELTA]
        for m in range(p):
            pred += beta[b, l, c, m] * work[m + 1]
            norm += work[m + 1] * work[m + 1]
        err = (work[0] - pred) / norm
        ok = True
        for m in range(p):
            q = qb[b, l, c, m] + dt_adapt * (
                -est[E_C1] * qb[b, l, c, m] + est[E_C2] * work[m + 1] * err
            )
            qb[b, l, c, m] = q
            bm = beta[b, l, c, m] + dt_adapt * q
            beta[b, l, c, m] = bm
            if not (abs(bm) <= est[E_BMAX]):
                ok = False
        if not ok:
            set_prior(beta, qb, b, l, c, p, est)
    # n recursive one-step forecasts, eq. (18), on increments with the guard.
    lim = est[E_GUARD] * dmax + est[E_FLOOR]
    value = g[c, 0]
    path[c, 0] = value
    if p == 2:
        # the default order in registers (the general loop reloads beta and h after every
        # store, since the arrays may alias)
        b0, b1, h0, h1 = beta[b, l, c, 0], beta[b, l, c, 1], work[0], work[1]
        for k in range(1, n + 1):
            d = _guard(b0 * h0 + b1 * h1, lim)
            h1 = h0
            h0 = d
            value += d
            path[c, k] = value
        return value
    h0 = p + 1  # the history h[m] is work[h0 + m]
    for m in range(p):
        work[h0 + m] = work[m]
    for k in range(1, n + 1):
        d = 0.0
        for m in range(p):
            d += beta[b, l, c, m] * work[h0 + m]
        d = _guard(d, lim)
        for m in range(p - 1, 0, -1):
            work[h0 + m] = work[h0 + m - 1]
        work[h0] = d
        value += d
        path[c, k] = value
    return value


@nb.njit(cache=True)
def aic_order(d: np.ndarray, p_max: int, m_fit: int) -> int:
    """Akaike's choice of the AR order of an increment series (the paper's selection of ``p``).

    Args:
        d: increments ``(>= m_fit + p_max,)``, newest first (``d[0]`` is ``D_1``).
        p_max: largest order tried, 1..8.
        m_fit: number of fitted increments ``M``: ``d[t] ~ sum_m beta_m d[t + m]`` for
            ``t = 0..M-1``, the same samples for every order, so the criteria compare.

    Returns:
        ``argmin_p M ln(RSS_p / M) + 2 p`` over ``p = 1..p_max`` (least squares by Cholesky on
        the normal equations with a ridge of 1e-10 of their trace; residuals below 1e-8 of the
        signal's energy count as zero and ties go to the smaller order, so a held or ramped
        signal gives 1).
    """
    gram = np.zeros((p_max, p_max))
    rhs = np.zeros(p_max)
    yy = 0.0
    for t in range(m_fit):
        y = d[t]
        yy += y * y
        for a in range(p_max):
            xa = d[t + 1 + a]
            rhs[a] += xa * y
            for c in range(a + 1):
                gram[a, c] += xa * d[t + 1 + c]
    tr = 0.0
    for a in range(p_max):
        tr += gram[a, a]
    ridge = 1e-10 * tr / p_max + 1e-300
    best, best_p = math.inf, 1
    chol = np.zeros((p_max, p_max))
    z = np.zeros(p_max)
    for p in range(1, p_max + 1):
        # the leading p x p block's Cholesky factor extends the previous one by a row
        a = p - 1
        for c in range(p):
            v = gram[a, c] + (ridge if c == a else 0.0)
            for k in range(c):
                v -= chol[a, k] * chol[c, k]
            if c == a:
                chol[a, a] = math.sqrt(v) if v > 0.0 else math.sqrt(ridge)
            else:
                chol[a, c] = v / chol[c, c]
        # RSS_p = y'y - |L^-1 r|^2 (forward substitution, also extends by one entry)
        v = rhs[a]
        for k in range(a):
            v -= chol[a, k] * z[k]
        z[a] = v / chol[a, a]
        explained = 0.0
        for k in range(p):
            explained += z[k] * z[k]
        # a relative floor: fits exact to rounding tie, and the smaller order wins
        rss = max(yy - explained, 0.0) + 1e-8 * yy + 1e-300
        crit = m_fit * math.log(rss / m_fit) + 2.0 * p
        if crit < best - 1e-9:
            best, best_p = crit, p
    return best_p


@nb.njit(cache=True)
def _forecast_series(times, values, t_now, beta, qb, est, dt_adapt):  # pragma: no cover - glue
    p = beta.shape[0]
    n = int(est[E_N])
    g = np.empty((1, p + 2))
    work = np.empty(2 * p + 2)
    path = np.empty((1, n + 1))
    age = t_now - times[-1]
    sigma = age / n
    for m in range(p + 2):
        g[0, m] = np.interp(times[-1] - m * sigma, times, values)
    return rsiop_component(
        g, beta.reshape(1, 1, 1, p), qb.reshape(1, 1, 1, p), 0, 0, 0, p, est, dt_adapt, work, path
    )


def rsiop_forecast(
    times: np.ndarray,
    values: np.ndarray,
    t_now: float,
    beta: np.ndarray,
    qb: np.ndarray,
    config: EstimatorConfig,
    dt_adapt: float = 0.0,
) -> float:
    """RSIOP forecast of one scalar signal from its received samples (for tests and study).

    Args:
        times: send times of the received samples ``(K,)`` [s], increasing.
        values: the samples ``(K,)``.
        t_now: the present [s], ``>= times[-1]``.
        beta, qb: coefficients and transition state ``(p,)``, updated in place.
        config: the estimator settings.
        dt_adapt: length of the adaptation step [s]; 0 forecasts with ``beta`` as is.

    Returns:
        The forecast of the signal at ``t_now``.
    """
    times = np.ascontiguousarray(times, dtype=float)
    values = np.ascontiguousarray(values, dtype=float)
    if times.ndim != 1 or times.shape != values.shape or times.size < 2:
        raise ValueError("times and values must be 1-D of the same length >= 2")
    if not t_now >= times[-1]:
        raise ValueError("t_now must not precede the newest sample")
    if beta.shape != (config.order,) or qb.shape != (config.order,):
        raise ValueError(f"beta and qb must have shape ({config.order},)")
    bc = np.ascontiguousarray(beta, dtype=float)
    qc = np.ascontiguousarray(qb, dtype=float)
    out = float(
        _forecast_series(times, values, float(t_now), bc, qc, config.to_array(), float(dt_adapt))
    )
    if bc is not beta:  # a copy was made (non-contiguous or another dtype): write back
        beta[...] = bc
    if qc is not qb:
        qb[...] = qc
    return out


# --------------------------------------------------------------------------------------------
# Inside the simulation kernel (inlined into kernel.step_formation)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def grid_weights(
    r_send: np.ndarray,
    b: int,
    l: int,
    newest: int,
    n_valid: int,
    rsize: int,
    s_new: float,
    sigma: float,
    gi: np.ndarray,
    gf: np.ndarray,
) -> None:
    """Indices ``gi`` and weights ``gf`` that interpolate a link's received history at the grid
    ``s_new - m sigma`` (m = 0..len(gi)-1): value = h[gi] + gf (h[gi+1] - h[gi]).

    ``r_send (B, L, R)`` is the ring buffer of send times [s], newest at ``newest``, ``n_valid``
    entries, sorted and nearly evenly spaced, so each target's position is guessed from the
    mean spacing and then corrected by a short walk (O(1) without losses). Before the oldest
    sample the value is clamped to it. The twin of ``np.interp`` (tests tie them)."""
    oldest = newest - (n_valid - 1)
    if oldest < 0:
        oldest += rsize
    span = r_send[b, l, newest] - r_send[b, l, oldest]
    mean_h = span / (n_valid - 1) if n_valid > 1 and span > 0.0 else 1.0
    for m in range(gi.shape[0]):
        target = s_new - m * sigma
        off = int((s_new - target) / mean_h)
        if off > n_valid - 1:
            off = n_valid - 1
        idx = newest - off
        if idx < 0:
            idx += rsize
        # walk back while the entry is later than the target
        while off < n_valid - 1 and r_send[b, l, idx] > target:
            off += 1
            idx = idx - 1 if idx > 0 else rsize - 1
        # walk forward while the next entry is not later than the target
        while off > 0:
            nxt = idx + 1 if idx < rsize - 1 else 0
            if r_send[b, l, nxt] > target:
                break
            off -= 1
            idx = nxt
        gi[m] = idx
        t0 = r_send[b, l, idx]
        if t0 > target or off == 0:
            gf[m] = 0.0  # before the oldest sample (clamp) or at the newest
        else:
            nxt = idx + 1 if idx < rsize - 1 else 0
            t1 = r_send[b, l, nxt]
            gf[m] = (target - t0) / (t1 - t0) if t1 > t0 else 1.0


@nb.njit(cache=True, inline="always")
def resample(
    r_state: np.ndarray, b: int, l: int, c0: int, gi: np.ndarray, gf: np.ndarray, out: np.ndarray
) -> None:
    """Components ``c0..9`` of a link's received history ``r_state (B, L, R, 10)`` at the grid
    of :func:`grid_weights`: ``out[c, m] = h[gi[m], c] + gf[m] (h[gi[m] + 1, c] - h[gi[m], c])``
    (ring buffer), ``m < len(gi)``; one pass over the grid (a sample's components are
    contiguous)."""
    rsize = r_state.shape[2]
    for m in range(gi.shape[0]):
        i0 = gi[m]
        i1 = i0 + 1 if i0 < rsize - 1 else 0
        f = gf[m]
        for c in range(c0, N_STATE):
            v0 = r_state[b, l, i0, c]
            out[c, m] = v0 + f * (r_state[b, l, i1, c] - v0)


@nb.njit(cache=True, inline="always")
def dead_reckoning(newest_state: np.ndarray, b: int, lk: int, age: float, phi: np.ndarray) -> None:
    """Constant-velocity extrapolation of link ``lk``'s newest sample ``newest_state[b, lk] (10,)``
    by ``age`` [s] into ``phi[lk]``: ``eta + J(eta) nu age`` (eq. 1), ``nu`` held."""
    th, ps = newest_state[b, lk, IX_THETA], newest_state[b, lk, IX_PSI]
    cth, sth, cps, sps = pose_trig(th, ps)
    xd, yd, zd = position_rate(
        newest_state[b, lk, IX_U], newest_state[b, lk, IX_V], newest_state[b, lk, IX_W],
        cth, sth, cps, sps,
    )  # fmt: skip
    phi[lk, IX_X] = newest_state[b, lk, IX_X] + age * xd
    phi[lk, IX_Y] = newest_state[b, lk, IX_Y] + age * yd
    phi[lk, IX_Z] = newest_state[b, lk, IX_Z] + age * zd
    phi[lk, IX_THETA] = th + age * newest_state[b, lk, IX_Q]
    phi[lk, IX_PSI] = ps + age * newest_state[b, lk, IX_R] / cth
    for c in range(IX_U, N_STATE):
        phi[lk, c] = newest_state[b, lk, c]


@nb.njit(cache=True, inline="always")
def pose_forecast(
    r_state: np.ndarray,
    b: int,
    lk: int,
    nw: int,
    vpath: np.ndarray,
    sigma: float,
    n_fc: int,
    htrig: np.ndarray,
    hkey: np.ndarray,
    phi: np.ndarray,
    etrig: np.ndarray,
) -> None:
    """The kinematic model's pose: carry the newest received pose ``r_state[b, lk, nw, :5]``
    along the forecast velocities ``vpath[5:10, 0..n_fc]`` (grid step ``sigma`` [s]) by
    ``eta_dot = J(eta) nu`` (midpoint rule) into ``phi[lk, :5]``, and the estimate's cos/sin of
    pitch and yaw into ``etrig[lk] (4,)``. The angles' cos/sin advance by rotations: libm only
    when a new sample arrives (``htrig[lk]`` caches the newest pose's, valid while ``hkey[lk]
    == nw``), none per forecast step."""
    px, py, pz = r_state[b, lk, nw, IX_X], r_state[b, lk, nw, IX_Y], r_state[b, lk, nw, IX_Z]
    th, ps = r_state[b, lk, nw, IX_THETA], r_state[b, lk, nw, IX_PSI]
    if hkey[lk] != nw:
        htrig[lk, 0], htrig[lk, 1], htrig[lk, 2], htrig[lk, 3] = pose_trig(th, ps)
        hkey[lk] = nw
    ct, st, cp, sp = htrig[lk, 0], htrig[lk, 1], htrig[lk, 2], htrig[lk, 3]
    for kk in range(n_fc):
        ua = 0.5 * (vpath[IX_U, kk] + vpath[IX_U, kk + 1])
        va = 0.5 * (vpath[IX_V, kk] + vpath[IX_V, kk + 1])
        wa = 0.5 * (vpath[IX_W, kk] + vpath[IX_W, kk + 1])
        qa = 0.5 * (vpath[IX_Q, kk] + vpath[IX_Q, kk + 1])
        ra = 0.5 * (vpath[IX_R, kk] + vpath[IX_R, kk + 1])
        # each half-step rotation is computed once and applied twice
        dth = 0.5 * sigma * qa
        cdt, sdt = cis(dth)
        cth, sth = rotate_by(ct, st, cdt, sdt)
        dps = 0.5 * sigma * ra / cth
        cdp, sdp = cis(dps)
        cps, sps = rotate_by(cp, sp, cdp, sdp)
        xd, yd, zd = position_rate(ua, va, wa, cth, sth, cps, sps)
        px += sigma * xd
        py += sigma * yd
        pz += sigma * zd
        th += 2.0 * dth
        ps += 2.0 * dps
        ct, st = rotate_by(cth, sth, cdt, sdt)
        cp, sp = rotate_by(cps, sps, cdp, sdp)
    phi[lk, IX_X] = px
    phi[lk, IX_Y] = py
    phi[lk, IX_Z] = pz
    phi[lk, IX_THETA] = th
    phi[lk, IX_PSI] = ps
    # the estimate's cos/sin: the rotations' (equal to libm's to 1e-12)
    etrig[lk, 0], etrig[lk, 1], etrig[lk, 2], etrig[lk, 3] = ct, st, cp, sp


# called, not inlined: it runs once a second per link and only with Akaike selection, and
# inlined, its IR made the kernel's parallel passes slower to compile; compiled under the
# kernel's floating-point options
@nb.njit(cache=True, **KERNEL_FP)
def aic_reselect(
    est: np.ndarray,
    r_state: np.ndarray,
    r_send: np.ndarray,
    b: int,
    lk: int,
    nw: int,
    nv: int,
    s_new: float,
    sigma: float,
    c_first: int,
    beta: np.ndarray,
    qbeta: np.ndarray,
    p_sel: np.ndarray,
    ga: np.ndarray,
    gia: np.ndarray,
    gfa: np.ndarray,
) -> None:
    """Akaike re-selection of each component's AR order ``p_sel[b, lk, c]`` (:func:`aic_order`)
    of link ``lk`` of formation ``b`` on the RSIOP grid ``s_new - m sigma`` of its received
    history ``r_state, r_send`` (newest ``nw``, ``nv`` valid): the coefficients above a
    component's new order are zeroed. Scratch: ``ga (10, M)``, ``gia, gfa (M,)``."""
    p_ord = beta.shape[3]
    grid_weights(r_send, b, lk, nw, nv, r_send.shape[2], s_new, sigma, gia, gfa)
    resample(r_state, b, lk, c_first, gia, gfa, ga)
    aic_w = int(est[E_AICW])
    n_aic = ga.shape[1]
    for c in range(c_first, N_STATE):
        for mm in range(n_aic - 1):
            ga[c, mm] = ga[c, mm] - ga[c, mm + 1]  # increments, newest first
        pn = aic_order(ga[c], p_ord, aic_w)
        for mm in range(pn, p_ord):
            beta[b, lk, c, mm] = 0.0
            qbeta[b, lk, c, mm] = 0.0
        p_sel[b, lk, c] = pn


@nb.njit(cache=True, inline="always")
def estimate_link(
    est: np.ndarray,
    b: int,
    lk: int,
    j: int,
    t: float,
    dt_adapt: float,
    aic_now: bool,
    age: float,
    x: np.ndarray,
    trg: np.ndarray,
    newest_state: np.ndarray,
    r_state: np.ndarray,
    r_send: np.ndarray,
    r_newest: np.ndarray,
    r_n: np.ndarray,
    beta: np.ndarray,
    qbeta: np.ndarray,
    p_sel: np.ndarray,
    phi: np.ndarray,
    etrig: np.ndarray,
    htrig: np.ndarray,
    hkey: np.ndarray,
    g: np.ndarray,
    gi: np.ndarray,
    gf: np.ndarray,
    work: np.ndarray,
    ga: np.ndarray,
    gia: np.ndarray,
    gfa: np.ndarray,
    vpath: np.ndarray,
) -> None:
    """The estimate ``phi[lk] (10,)`` of sender ``j`` by link ``lk`` of formation ``b`` at ``t``
    [s], and its cos/sin of pitch and yaw ``etrig[lk] (4,)``, by the estimator ``est``
    (packed :class:`EstimatorConfig`):

    * oracle: the truth ``x[b, j]`` (its cos/sin ``trg[j]``);
    * delayed (and any estimator while the newest sample is current, ``age <= 1e-12``): the
      newest sample ``newest_state[b, lk]``;
    * dead reckoning: :func:`dead_reckoning` of the newest sample over ``age`` [s];
    * RSIOP: the received history ``r_state, r_send (B, L, R, ...)`` (ring buffers, newest
      ``r_newest``, ``r_n`` valid) resampled on the grid ``sigma = (t - s_newest) / n``
      (:func:`grid_weights`, :func:`resample`), per component the adaptive AR forecast
      (:func:`rsiop_component`, one adaptation step of ``dt_adapt`` [s], 0 skips it) and, for
      the kinematic model, the pose carried along the forecast velocities
      (:func:`pose_forecast`). With Akaike selection, ``aic_now`` re-selects each
      component's order ``p_sel (B, L, 10)`` first (:func:`aic_order`).

    ``beta, qbeta (B, L, 10, P)`` are the AR states; ``htrig, hkey`` the pose forecast's cache;
    the rest is scratch: ``g (10, P + 2)``, ``gi, gf (P + 2,)``, ``work
    (2 P + 2,)``, ``ga (10, M)``, ``gia, gfa (M,)`` for the AIC window of ``M`` grid points,
    ``vpath (10, n + 1)``.
    """
    kind = est[E_KIND]
    have_trig = False
    if kind == EK_ORACLE:
        for c in range(N_STATE):
            phi[lk, c] = x[b, j, c]
        for c in range(4):
            etrig[lk, c] = trg[j, c]
        have_trig = True
    elif kind == EK_DELAYED or age <= 1e-12:
        for c in range(N_STATE):
            phi[lk, c] = newest_state[b, lk, c]
    elif kind == EK_DEAD_RECKONING:
        dead_reckoning(newest_state, b, lk, age, phi)
    else:
        nw = r_newest[b, lk]
        n_fc = int(est[E_N])
        p_ord = beta.shape[3]
        use_aic = est[E_SEL] == OS_AIC
        s_new = r_send[b, lk, nw]
        sigma = (t - s_new) / n_fc
        nv = r_n[b, lk]
        rsize = r_send.shape[2]
        kinematic = est[E_MODEL] == EM_KINEMATIC
        c_first = IX_U if kinematic else 0
        if use_aic and aic_now:
            aic_reselect(
                est, r_state, r_send, b, lk, nw, nv, s_new, sigma, c_first, beta, qbeta, p_sel,
                ga, gia, gfa,
            )  # fmt: skip
        grid_weights(r_send, b, lk, nw, nv, rsize, s_new, sigma, gi, gf)
        resample(r_state, b, lk, c_first, gi, gf, g)
        for c in range(c_first, N_STATE):
            p_c = p_sel[b, lk, c] if use_aic else p_ord
            phi[lk, c] = rsiop_component(g, beta, qbeta, b, lk, c, p_c, est, dt_adapt, work, vpath)
        if kinematic:
            pose_forecast(r_state, b, lk, nw, vpath, sigma, n_fc, htrig, hkey, phi, etrig)
            have_trig = True
    if not have_trig:
        etrig[lk, 0], etrig[lk, 1], etrig[lk, 2], etrig[lk, 3] = pose_trig(
            phi[lk, IX_THETA], phi[lk, IX_PSI]
        )
