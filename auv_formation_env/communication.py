"""Acoustic links: delay models, message periods and packet loss (Section 3, Table 3's text).

A link ``j -> i`` carries packets of the sender's state ``Phi_j = [eta_j, nu_j]`` stamped with
their send time. A packet sent at ``s`` arrives at ``a(s)``:

* ``harmonic`` (and ``constant``) delays are the paper's ``tau_ij(t)``, read at the receiver:
  the packet sent at ``s`` arrives at the ``a`` with ``a - tau(a) = s``, so at time ``t`` the
  receiver holds ``Phi_j(t - tau(t))`` to the step's resolution. This needs ``|tau'| < 1``.
* ``acoustic``: ``a = s + |p_i(s) - p_j(s)| / c + processing + U(0, jitter)``; with jitter,
  packets may arrive out of order.

A packet is delivered at the first step ``t_k >= a``. Each packet is lost independently
(``bernoulli``) or through a two-state Gilbert-Elliott chain (``gilbert_elliott``, bursty: the
chain moves between a good and a bad state at each send, each with its own loss rate).
Links from the virtual leader are exact: its trajectory is loaded on board (the paper's AUV1).

Before ``t = 0`` the vehicles rested at their initial states and were already transmitting, so
at ``t = 0`` each receiver holds a history of the (constant) initial state of its neighbours,
the newest sample as old as the link's delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from .checks import is_nonnegative, is_positive
from .dynamics import N_STATE
from .faults import link_faults
from .layout import LK_DELIV, LK_LOST, LK_OVER, LK_SENT, PackedRow
from .rng import uniform
from .signals import Harmonic, pack_signals, sig_value, sig_value_rate

__all__ = [
    "DelayModel",
    "LossModel",
    "LinkConfig",
    "DELAY_MODELS",
    "LOSS_MODELS",
    "LINK_ROW",
    "arrival_time",
    "send",
    "deliver",
    "prestart",
    "acoustic_arrival",
    "acoustic_delay",
    "delay_at_rest",
    "prestart_delays",
]

DELAY_MODELS = {"constant": 0, "harmonic": 0, "acoustic": 1}
LOSS_MODELS = {"none": 0, "bernoulli": 1, "gilbert_elliott": 2}
DM_RECEIVE_TIME, DM_ACOUSTIC = DELAY_MODELS["harmonic"], DELAY_MODELS["acoustic"]
LM_NONE, LM_BERNOULLI = LOSS_MODELS["none"], LOSS_MODELS["bernoulli"]
LM_GILBERT_ELLIOTT = LOSS_MODELS["gilbert_elliott"]

#: The counter-based uniform draws of one packet (message ``m`` of link ``lk`` uses counters
#: ``N_DRAWS (m L + lk) + U_*`` of the formation's link key): loss, Gilbert-Elliott transition,
#: acoustic jitter, burst-loss fault.
U_LOSS, U_TRANSITION, U_JITTER, U_BURST = range(4)
N_DRAWS = 4
#: Mixed into a formation's key for its link draws (kept apart from its current draws).
LINK_KEY = np.uint64(0x632BE59BD9B4E019)


@dataclass(frozen=True)
class DelayModel:
    """Delay of one link.

    Attributes:
        model: ``"constant"``, ``"harmonic"`` (the paper's ``tau(t)``) or ``"acoustic"``.
        signal: the delay ``tau(t)`` [s] for ``constant``/``harmonic``; must stay >= 0 and
            change slower than time (``|tau'| < 1``).
        sound_speed: ``acoustic``: speed of sound [m/s].
        processing: ``acoustic``: fixed extra latency (coding, parsing) [s], >= 0.
        jitter: ``acoustic``: extra delay uniform in ``[0, jitter]`` [s], >= 0.
        max_delay: bound on any delay of this link [s], used to size buffers; ``None`` derives
            it (``harmonic``: ``bias + sum |amp|``; ``acoustic``: ``processing + jitter +
            1000 m / sound_speed``). A longer delay drops the packet (counted as overflow).
    """

    model: str = "constant"
    signal: Harmonic = field(default_factory=Harmonic)
    sound_speed: float = 1500.0
    processing: float = 0.0
    jitter: float = 0.0
    max_delay: float | None = None

    def __post_init__(self) -> None:
        if self.model not in DELAY_MODELS:
            raise ValueError(
                f"delay 'model' must be one of {sorted(DELAY_MODELS)}, got {self.model!r}"
            )
        if not isinstance(self.signal, Harmonic):
            raise ValueError("delay 'signal' must be a Harmonic")
        s = self.signal
        if self.model in ("constant", "harmonic"):
            if s.slope != 0.0:
                raise ValueError("delay: a harmonic delay has no slope (it would leave any bound)")
            low = s.bias - sum(abs(a) for a, _, _ in s.terms)
            if low < 0.0:
                raise ValueError(
                    f"delay must stay >= 0 [s]; this one reaches {low:.6g} s "
                    "(bias minus the sum of amplitudes)"
                )
            rate = sum(abs(a * w) for a, w, _ in s.terms)
            if rate >= 1.0:
                raise ValueError(
                    f"delay must change slower than time (|tau'| < 1); its rate reaches {rate:.6g}"
                )
            if self.model == "constant" and s.terms:
                raise ValueError("delay: model 'constant' has no harmonic terms; use 'harmonic'")
        for name in ("processing", "jitter"):
            v = getattr(self, name)
            if not is_nonnegative(v):
                raise ValueError(f"delay '{name}' must be a finite number >= 0 [s], got {v!r}")
        if not is_positive(self.sound_speed):
            raise ValueError(f"delay 'sound_speed' must be > 0 [m/s], got {self.sound_speed!r}")
        if self.max_delay is not None and not is_nonnegative(self.max_delay):
            raise ValueError(f"delay 'max_delay' must be >= 0 [s], got {self.max_delay!r}")

    @classmethod
    def constant(cls, tau: float) -> DelayModel:
        """A constant delay ``tau`` [s]."""
        if not is_nonnegative(tau):
            raise ValueError(f"delay must be a finite number >= 0 [s], got {tau!r}")
        return cls(model="constant", signal=Harmonic.constant(tau))

    @classmethod
    def harmonic(cls, signal: Harmonic) -> DelayModel:
        """A time-varying delay ``tau(t)`` (the paper's form)."""
        return cls(model="harmonic", signal=signal)

    @property
    def bound(self) -> float:
        """Upper bound on this link's delay [s]."""
        if self.max_delay is not None:
            return float(self.max_delay)
        if self.model == "acoustic":
            return self.processing + self.jitter + 1000.0 / self.sound_speed
        return self.signal.bias + sum(abs(a) for a, _, _ in self.signal.terms)

    def to_dict(self) -> dict:
        """Plain dict (for TOML/JSON)."""
        if self.model == "acoustic":
            d = {
                "model": "acoustic",
                "sound_speed": self.sound_speed,
                "processing": self.processing,
                "jitter": self.jitter,
            }
        else:
            d = {"model": self.model, "bias": self.signal.bias}
            if self.signal.terms:
                d["cos"] = [list(t) for t in self.signal.terms]
        if self.max_delay is not None:
            d["max_delay"] = self.max_delay
        return d


@dataclass(frozen=True)
class LossModel:
    """Packet loss of one link.

    Attributes:
        model: ``"none"``, ``"bernoulli"`` or ``"gilbert_elliott"``.
        p: ``bernoulli``: loss probability per packet in [0, 1].
        p_good_bad: ``gilbert_elliott``: probability per packet of going from good to bad.
        p_bad_good: ``gilbert_elliott``: probability per packet of going from bad to good.
        loss_good: ``gilbert_elliott``: loss probability in the good state.
        loss_bad: ``gilbert_elliott``: loss probability in the bad state.
    """

    model: str = "none"
    p: float = 0.0
    p_good_bad: float = 0.0
    p_bad_good: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in LOSS_MODELS:
            raise ValueError(
                f"loss 'model' must be one of {sorted(LOSS_MODELS)}, got {self.model!r}"
            )
        for name in ("p", "p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"loss '{name}' must be a probability in [0, 1], got {v!r}")

    @property
    def mean_loss(self) -> float:
        """Long-run fraction of packets lost."""
        if self.model == "none":
            return 0.0
        if self.model == "bernoulli":
            return self.p
        s = self.p_good_bad + self.p_bad_good
        pi_bad = self.p_good_bad / s if s > 0 else 0.0
        return (1 - pi_bad) * self.loss_good + pi_bad * self.loss_bad

    def to_dict(self) -> dict:
        """Plain dict (for TOML/JSON)."""
        if self.model == "none":
            return {"model": "none"}
        if self.model == "bernoulli":
            return {"model": "bernoulli", "p": self.p}
        return {
            "model": "gilbert_elliott",
            "p_good_bad": self.p_good_bad,
            "p_bad_good": self.p_bad_good,
            "loss_good": self.loss_good,
            "loss_bad": self.loss_bad,
        }


@dataclass(frozen=True)
class LinkConfig:
    """One acoustic link: delay, message period and loss.

    Attributes:
        delay: the :class:`DelayModel`.
        period: seconds between packets; ``None`` sends at every simulation step (the paper).
        loss: the :class:`LossModel`.
    """

    delay: DelayModel = field(default_factory=DelayModel)
    period: float | None = None
    loss: LossModel = field(default_factory=LossModel)

    def __post_init__(self) -> None:
        if self.period is not None and not is_positive(self.period):
            raise ValueError(f"link 'period' must be > 0 [s] (or omitted), got {self.period!r}")

    def period_steps(self, dt: float) -> int:
        """The period in whole simulation steps (>= 1)."""
        if self.period is None:
            return 1
        return max(1, int(round(self.period / dt)))

    def to_dict(self) -> dict:
        """Plain dict (for TOML/JSON)."""
        d: dict = {"delay": self.delay.to_dict(), "loss": self.loss.to_dict()}
        if self.period is not None:
            d["period"] = self.period
        return d


#: Packed links ``Simulation.lrow (B, L, N_LINKROW)``, one row per link (:func:`pack_links`).
LINK_ROW = PackedRow(
    "lrow",
    [
        ("delay_model", 1, "code", "0 receive-time harmonic, 1 acoustic (DELAY_MODELS)"),
        ("sound_speed", 1, "m/s", "acoustic: speed of sound"),
        ("processing", 1, "s", "acoustic: fixed extra latency"),
        ("jitter", 1, "s", "acoustic: extra delay uniform in [0, jitter]"),
        ("period", 1, "steps", "message period (a whole number, as a float)"),
        ("loss_model", 1, "code", "0 none, 1 Bernoulli, 2 Gilbert-Elliott (LOSS_MODELS)"),
        ("p_loss", 1, "-", "Bernoulli loss probability"),
        ("p_good_bad", 1, "-", "Gilbert-Elliott: probability good -> bad per packet"),
        ("p_bad_good", 1, "-", "Gilbert-Elliott: probability bad -> good per packet"),
        ("loss_good", 1, "-", "Gilbert-Elliott: loss probability in the good state"),
        ("loss_bad", 1, "-", "Gilbert-Elliott: loss probability in the bad state"),
        ("max_delay", 1, "s", "bound on any delay of the link (sizes the buffers)"),
    ],
)
L_DELAY_MODEL = LINK_ROW.offset("delay_model")
L_SOUND = LINK_ROW.offset("sound_speed")
L_PROC = LINK_ROW.offset("processing")
L_JITTER = LINK_ROW.offset("jitter")
L_PERIOD = LINK_ROW.offset("period")
L_LOSS_MODEL = LINK_ROW.offset("loss_model")
L_P = LINK_ROW.offset("p_loss")
L_PGB = LINK_ROW.offset("p_good_bad")
L_PBG = LINK_ROW.offset("p_bad_good")
L_LG = LINK_ROW.offset("loss_good")
L_LB = LINK_ROW.offset("loss_bad")
L_MAXDELAY = LINK_ROW.offset("max_delay")
N_LINKROW = LINK_ROW.width


def pack_links(links: list[LinkConfig], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Packed link rows ``(L, N_LINKROW)`` (:data:`LINK_ROW`) and delay signals
    ``(L, 2 + 3K)``."""
    rows = np.zeros((len(links), N_LINKROW))
    for k, link in enumerate(links):
        d, loss = link.delay, link.loss
        rows[k] = LINK_ROW.pack(
            {
                "delay_model": DELAY_MODELS[d.model],
                "sound_speed": d.sound_speed,
                "processing": d.processing,
                "jitter": d.jitter,
                "period": link.period_steps(dt),
                "loss_model": LOSS_MODELS[loss.model],
                "p_loss": loss.p,
                "p_good_bad": loss.p_good_bad,
                "p_bad_good": loss.p_bad_good,
                "loss_good": loss.loss_good,
                "loss_bad": loss.loss_bad,
                "max_delay": d.bound,
            }
        )
    signals = pack_signals([link.delay.signal for link in links])
    return rows, signals


@nb.njit(cache=True, inline="always")
def arrival_time(sig: np.ndarray, s: float) -> float:
    """Arrival ``a`` with ``a - tau(a) = s`` for a receive-time delay ``tau``.

    ``f(a) = a - tau(a) - s`` is increasing (``f' = 1 - tau' > 0`` since ``|tau'| < 1``), so the
    root is unique. Newton's method, safeguarded by bisection inside the bracket
    ``s + [bias - sum |amp|, bias + sum |amp|]`` (a delay signal has no slope), converges to
    machine precision for any admissible delay (a fixed number of fixed-point iterations does
    not when ``|tau'|`` approaches 1).
    """
    spread = 0.0
    for m in range((sig.shape[0] - 2) // 3):
        spread += abs(sig[2 + 3 * m])
    lo = s + sig[0] - spread
    hi = s + sig[0] + spread
    if sig[1] != 0.0:  # not a valid delay signal; no bracket
        lo = -math.inf
        hi = math.inf
    a = s + sig_value(sig, s)
    for _ in range(100):
        tau, dtau = sig_value_rate(sig, a)
        f = a - tau - s
        if f == 0.0:
            return a
        if f < 0.0:
            lo = a
        else:
            hi = a
        den = 1.0 - dtau
        a_new = a - f / den if den > 1e-12 else 0.5 * (lo + hi)
        if not (lo < a_new < hi):
            a_new = 0.5 * (lo + hi)
        if abs(a_new - a) <= 1e-14 * max(1.0, abs(a)):
            return a_new
        a = a_new
    return a


# --------------------------------------------------------------------------------------------
# Inside the simulation kernel (inlined into kernel.step_formation)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def distance(x: np.ndarray, b: int, i: int, j: int) -> float:
    """``|p_i - p_j|`` [m] of AUVs ``i`` and ``j`` of formation ``b``, states ``x (B, N, 10)``."""
    dd = 0.0
    for c in range(3):
        dd += (x[b, i, c] - x[b, j, c]) ** 2
    return math.sqrt(dd)


@nb.njit(cache=True, inline="always")
def acoustic_arrival(
    t_send: float, dist: float, lrow: np.ndarray, b: int, lk: int, jitter_u: float
) -> float:
    """The ``acoustic`` model of link ``lk`` of formation ``b``: the arrival time [s] of a packet
    sent at ``t_send`` [s] over ``dist`` [m], ``t_send + dist / sound_speed + processing +
    jitter * jitter_u`` (summed in that order), ``jitter_u`` uniform in [0, 1). The one
    implementation: packets in flight (:func:`send`), and through :func:`acoustic_delay` the
    pre-start packets (:func:`delay_at_rest`, no jitter) and the pre-start history
    (:func:`prestart_delays`)."""
    return (
        t_send
        + dist / lrow[b, lk, L_SOUND]
        + lrow[b, lk, L_PROC]
        + lrow[b, lk, L_JITTER] * jitter_u
    )


@nb.njit(cache=True, inline="always")
def acoustic_delay(dist: float, lrow: np.ndarray, b: int, lk: int, jitter_u: float) -> float:
    """The ``acoustic`` model's delay [s] of link ``lk`` of formation ``b`` over ``dist`` [m]:
    :func:`acoustic_arrival` of a packet sent at 0, ``dist / sound_speed + processing + jitter
    * jitter_u`` (exactly: ``0 + x`` is ``x``)."""
    return acoustic_arrival(0.0, dist, lrow, b, lk, jitter_u)


@nb.njit(cache=True, inline="always")
def delay_at_rest(
    lrow: np.ndarray,
    lsig: np.ndarray,
    x0: np.ndarray,
    b: int,
    lk: int,
    i: int,
    j: int,
    t: float,
) -> float:
    """The delay [s] at receive time ``t`` of link ``lk`` (``j -> i``) of formation ``b`` while
    the vehicles rest at ``x0 (B, N, 10)`` (before ``t = 0``): ``tau(t)`` of a receive-time
    delay (``lsig (B, L, 2 + 3K)``), or the acoustic delay over the initial distance without
    jitter."""
    if lrow[b, lk, L_DELAY_MODEL] == DM_RECEIVE_TIME:
        return sig_value(lsig[b, lk], t)
    return acoustic_delay(distance(x0, b, i, j), lrow, b, lk, 0.0)


@nb.njit(cache=True)
def prestart_delays(
    lrow: np.ndarray,
    lsig: np.ndarray,
    x0: np.ndarray,
    link_recv: np.ndarray,
    link_send: np.ndarray,
    sel: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover - thin compiled loop
    """``out (M, L)``: :func:`delay_at_rest` at ``t = 0`` of every link of the formations
    ``sel (M,)``: the age of the newest pre-start sample each receiver starts with."""
    for m in range(sel.shape[0]):
        for lk in range(link_recv.shape[0]):
            out[m, lk] = delay_at_rest(
                lrow, lsig, x0, sel[m], lk, link_recv[lk], link_send[lk], 0.0
            )


@nb.njit(cache=True, inline="always")
def packet_lost(
    lrow: np.ndarray, ge_bad: np.ndarray, b: int, lk: int, key: np.uint64, counter: np.int64
) -> bool:
    """Whether the loss model of link ``lk`` loses the packet whose draws start at ``counter``;
    a Gilbert-Elliott chain ``ge_bad (B, L)`` (1 = bad) moves first."""
    lm = lrow[b, lk, L_LOSS_MODEL]
    if lm == LM_BERNOULLI:
        return uniform(key, counter + U_LOSS) < lrow[b, lk, L_P]
    if lm == LM_GILBERT_ELLIOTT:
        if ge_bad[b, lk] == 1:
            if uniform(key, counter + U_TRANSITION) < lrow[b, lk, L_PBG]:
                ge_bad[b, lk] = 0
        else:
            if uniform(key, counter + U_TRANSITION) < lrow[b, lk, L_PGB]:
                ge_bad[b, lk] = 1
        pl = lrow[b, lk, L_LB] if ge_bad[b, lk] == 1 else lrow[b, lk, L_LG]
        return uniform(key, counter + U_LOSS) < pl
    return False


@nb.njit(cache=True, inline="always")
def send(
    b: int,
    lk: int,
    k: int,
    t: float,
    i: int,
    j: int,
    key: np.uint64,
    x: np.ndarray,
    lrow: np.ndarray,
    lsig: np.ndarray,
    faults: np.ndarray,
    ge_bad: np.ndarray,
    q_state: np.ndarray,
    q_send: np.ndarray,
    q_arr: np.ndarray,
    q_head: np.ndarray,
    q_cnt: np.ndarray,
    last_arr: np.ndarray,
    lacc: np.ndarray,
) -> None:
    """Step ``k`` (time ``t`` [s]) of link ``lk`` (``j -> i``) of formation ``b``: when its
    period divides ``k``, send the state ``x[b, j]``: lost (loss model, faults) or queued with
    its send and arrival times in the FIFO ring ``q_* (B, L, Q, ...)``; a packet arrives no
    earlier than the previous one (a FIFO modem), and one beyond the link's delay bound (or a
    full queue) is dropped. Counts go to ``lacc`` (``LK_SENT``, ``LK_LOST``, ``LK_OVER``)."""
    per = int(lrow[b, lk, L_PERIOD])
    if k % per != 0:
        return
    n_links = lrow.shape[1]
    lacc[b, lk, LK_SENT] += 1.0
    cnt = (np.int64(k // per) * n_links + lk) * N_DRAWS
    lost = packet_lost(lrow, ge_bad, b, lk, key, cnt)
    f_lost, extra = link_faults(faults, b, lk, j, t, key, cnt + U_BURST)
    if lost or f_lost:
        lacc[b, lk, LK_LOST] += 1.0
        return
    if lrow[b, lk, L_DELAY_MODEL] == DM_RECEIVE_TIME:
        arr = arrival_time(lsig[b, lk], t)
    else:
        arr = acoustic_arrival(t, distance(x, b, i, j), lrow, b, lk, uniform(key, cnt + U_JITTER))
    arr += extra
    if arr < last_arr[b, lk]:
        arr = last_arr[b, lk]
    hq = q_send.shape[2]
    if arr - t > lrow[b, lk, L_MAXDELAY] + 1e-9 or q_cnt[b, lk] >= hq:
        lacc[b, lk, LK_OVER] += 1.0
        return
    slot = (q_head[b, lk] + q_cnt[b, lk]) % hq
    q_send[b, lk, slot] = t
    q_arr[b, lk, slot] = arr
    for c in range(N_STATE):
        q_state[b, lk, slot, c] = x[b, j, c]
    q_cnt[b, lk] += 1
    last_arr[b, lk] = arr


@nb.njit(cache=True, inline="always")
def deliver(
    b: int,
    lk: int,
    t: float,
    spacing: float,
    smooth: bool,
    q_state: np.ndarray,
    q_send: np.ndarray,
    q_arr: np.ndarray,
    q_head: np.ndarray,
    q_cnt: np.ndarray,
    r_state: np.ndarray,
    r_send: np.ndarray,
    r_newest: np.ndarray,
    r_n: np.ndarray,
    newest_state: np.ndarray,
    newest_send: np.ndarray,
    lacc: np.ndarray,
) -> int:
    """Deliver, in send order, link ``lk``'s packets that have arrived by ``t`` [s]: each
    becomes the newest sample ``newest_state, newest_send`` and enters the received history
    ``r_state, r_send`` (ring buffers of ``R``, ``r_n`` valid, newest ``r_newest``; a sample
    closer than ``spacing`` [s] to the one before replaces the newest). With ``smooth`` (RSIOP's
    pair averaging) the history holds the mean of two consecutive samples at their mid time, which
    removes the sender's Nyquist ripple that an n-step trend forecast would amplify about
    ``1 + n sum beta`` times. Returns the number delivered (counted in ``LK_DELIV``)."""
    hq = q_send.shape[2]
    rsize = r_send.shape[2]
    n_del = 0
    while q_cnt[b, lk] > 0 and q_arr[b, lk, q_head[b, lk]] <= t + 1e-9:
        hd = q_head[b, lk]
        nw = r_newest[b, lk]
        prev = nw - 1 if nw > 0 else rsize - 1
        if r_n[b, lk] < 2 or r_send[b, lk, nw] - r_send[b, lk, prev] >= spacing:
            nw = nw + 1 if nw < rsize - 1 else 0
            r_newest[b, lk] = nw
            if r_n[b, lk] < rsize:
                r_n[b, lk] += 1
        s_pk = q_send[b, lk, hd]
        if smooth:
            r_send[b, lk, nw] = 0.5 * (s_pk + newest_send[b, lk])
            for c in range(N_STATE):
                r_state[b, lk, nw, c] = 0.5 * (q_state[b, lk, hd, c] + newest_state[b, lk, c])
        else:
            r_send[b, lk, nw] = s_pk
            for c in range(N_STATE):
                r_state[b, lk, nw, c] = q_state[b, lk, hd, c]
        newest_send[b, lk] = s_pk
        for c in range(N_STATE):
            newest_state[b, lk, c] = q_state[b, lk, hd, c]
        q_head[b, lk] = hd + 1 if hd < hq - 1 else 0
        q_cnt[b, lk] -= 1
        lacc[b, lk, LK_DELIV] += 1.0
        n_del += 1
    return n_del


@nb.njit(cache=True, inline="always")
def prestart(
    b: int,
    lk: int,
    t: float,
    dt: float,
    i: int,
    j: int,
    x0: np.ndarray,
    lrow: np.ndarray,
    lsig: np.ndarray,
    newest_send: np.ndarray,
) -> None:
    """Before link ``lk``'s first real packet, the pre-start packets (the initial state
    ``x0[b, j]``, sent at ``t - tau(t) < 0`` on the send grid) keep arriving: the newest
    sample's send time ``newest_send[b, lk]`` [s] follows them, so its age is the delay."""
    if newest_send[b, lk] < 0.0:
        sv = t - delay_at_rest(lrow, lsig, x0, b, lk, i, j, t)
        per_t = int(lrow[b, lk, L_PERIOD]) * dt
        sv = math.floor(sv / per_t + 1e-9) * per_t
        if newest_send[b, lk] < sv < 0.0:
            newest_send[b, lk] = sv
