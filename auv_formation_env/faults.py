"""Fault injection: link outages, burst losses, delay spikes, actuator faults, a lost AUV.

Every fault has a start time and a duration [s] (active on ``start <= t < start + duration``):

==================  ==============  ===========================================================
kind                target          effect while active
==================  ==============  ===========================================================
``link_outage``     link ``(i, j)``  no packet sent on the link arrives
``burst_loss``      link ``(i, j)``  each packet is lost with probability ``value``
``delay_spike``     link ``(i, j)``  packets sent then take ``value`` [s] longer
``actuator_stuck``  AUV, channel    the channel applies ``value`` [N or N m] whatever the command
``actuator_gain``   AUV, channel    the channel applies ``value`` (in [0, 1]) times its output
``actuator_limit``  AUV, channel    the channel saturates at ``value`` [N or N m] (> 0)
``auv_lost``        AUV             it stops transmitting and its thrusters stop: it drifts
==================  ==============  ===========================================================

The estimators degrade gracefully: the age of the newest message grows and every controller acts
on the best estimate it has. Metrics report what happened and how long recovery took.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from .checks import is_real
from .layout import PackedRow
from .rng import uniform

__all__ = [
    "Fault",
    "KINDS",
    "LINK_KINDS",
    "AUV_KINDS",
    "pack_faults",
    "N_FAULT",
    "FAULT_ROW",
    "actuator_faults",
    "link_faults",
]

LINK_KINDS = ("link_outage", "burst_loss", "delay_spike")
ACTUATOR_KINDS = ("actuator_stuck", "actuator_gain", "actuator_limit")
AUV_KINDS = (*ACTUATOR_KINDS, "auv_lost")
KINDS = {k: n for n, k in enumerate((*LINK_KINDS, *AUV_KINDS))}
CHANNELS = ("T1", "T4", "T5")

# The kernel codes of KINDS, by name (the link kinds come first: every AUV kind is >= FK_AUV).
FK_NONE = -1  # an unused row
FK_LINK_OUTAGE = KINDS["link_outage"]
FK_BURST_LOSS = KINDS["burst_loss"]
FK_DELAY_SPIKE = KINDS["delay_spike"]
FK_ACTUATOR_STUCK = KINDS["actuator_stuck"]
FK_ACTUATOR_GAIN = KINDS["actuator_gain"]
FK_ACTUATOR_LIMIT = KINDS["actuator_limit"]
FK_AUV_LOST = KINDS["auv_lost"]
FK_AUV = KINDS[AUV_KINDS[0]]

#: Packed faults ``Simulation.faults (B, F, N_FAULT)``, one row per fault (:func:`pack_faults`).
FAULT_ROW = PackedRow(
    "faults",
    [
        ("kind", 1, "code", "the fault's kind (KINDS; -1 an unused row)"),
        ("target", 1, "index", "the link (link faults) or the AUV, 0-based"),
        ("channel", 1, "index", "actuator faults: the channel (0 T1, 1 T4, 2 T5)"),
        ("start", 1, "s", "start of the fault"),
        ("end", 1, "s", "end of the fault (active on start <= t < end)"),
        ("value", 1, "kind's", "the kind's value (probability, seconds, N or N m, gain)"),
    ],
)
F_KIND = FAULT_ROW.offset("kind")
F_TARGET = FAULT_ROW.offset("target")
F_CHANNEL = FAULT_ROW.offset("channel")
F_START = FAULT_ROW.offset("start")
F_END = FAULT_ROW.offset("end")
F_VALUE = FAULT_ROW.offset("value")
N_FAULT = FAULT_ROW.width


@dataclass(frozen=True)
class Fault:
    """One fault.

    Attributes:
        kind: one of :data:`KINDS` (module docstring).
        start: start time [s], >= 0.
        duration: duration [s], > 0.
        link: ``(receiver, sender)`` AUV numbers of the link (link faults).
        auv: AUV number, 1-based (actuator faults and ``auv_lost``).
        channel: ``"T1"``, ``"T4"`` or ``"T5"`` (actuator faults).
        value: loss probability, extra delay [s], stuck output, gain or limit (see the table).
    """

    kind: str
    start: float
    duration: float
    link: tuple[int, int] | None = None
    auv: int | None = None
    channel: str | None = None
    value: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise ValueError(f"fault 'kind' must be one of {list(KINDS)}, got {self.kind!r}")
        for name in ("start", "duration", "value"):
            v = getattr(self, name)
            if not is_real(v):
                raise ValueError(f"fault '{name}' must be a finite number, got {v!r}")
        if self.start < 0:
            raise ValueError(f"fault 'start' must be >= 0 [s], got {self.start}")
        if self.duration <= 0:
            raise ValueError(f"fault 'duration' must be > 0 [s], got {self.duration}")
        if self.kind in LINK_KINDS:
            if self.link is None or len(tuple(self.link)) != 2:
                raise ValueError(f"fault '{self.kind}' needs link = [receiver, sender]")
            object.__setattr__(self, "link", tuple(int(v) for v in self.link))
            if self.auv is not None or self.channel is not None:
                raise ValueError(f"fault '{self.kind}' takes a link, not an auv or channel")
        else:
            if isinstance(self.auv, bool) or not isinstance(self.auv, (int, np.integer)):
                raise ValueError(f"fault '{self.kind}' needs auv = an AUV number (1-based)")
            if self.link is not None:
                raise ValueError(f"fault '{self.kind}' takes an auv, not a link")
        if self.kind in ACTUATOR_KINDS and (
            not isinstance(self.channel, str) or self.channel not in CHANNELS
        ):
            raise ValueError(f"fault '{self.kind}' needs channel = one of {list(CHANNELS)}")
        if self.kind == "auv_lost" and self.channel is not None:
            raise ValueError("fault 'auv_lost' takes no channel")
        if self.kind == "burst_loss" and not 0.0 <= self.value <= 1.0:
            raise ValueError(f"burst_loss 'value' is a probability in [0, 1], got {self.value}")
        if self.kind == "delay_spike" and self.value < 0:
            raise ValueError(f"delay_spike 'value' must be >= 0 [s], got {self.value}")
        if self.kind == "actuator_gain" and not 0.0 <= self.value <= 1.0:
            raise ValueError(f"actuator_gain 'value' must be in [0, 1], got {self.value}")
        if self.kind == "actuator_limit" and not self.value > 0:
            raise ValueError(f"actuator_limit 'value' must be > 0, got {self.value}")

    @property
    def end(self) -> float:
        """End time [s] (exclusive)."""
        return self.start + self.duration

    def to_dict(self) -> dict:
        """Plain dict (for TOML)."""
        d: dict = {"kind": self.kind, "start": self.start, "duration": self.duration}
        if self.link is not None:
            d["link"] = list(self.link)
        if self.auv is not None:
            d["auv"] = self.auv
        if self.channel is not None:
            d["channel"] = self.channel
        if self.kind not in ("link_outage", "auv_lost"):
            d["value"] = self.value
        return d


def pack_faults(faults, edges, n_auv: int, width: int | None = None) -> np.ndarray:
    """Packed rows ``(F, N_FAULT)`` for the kernel (unused rows have kind -1).

    Args:
        faults: the :class:`Fault` sequence.
        edges: the graph's edges ``((receiver, sender), ...)``.
        n_auv: number of AUVs.
        width: number of rows (default ``len(faults)``, at least 1).
    """
    link_edges = [(i, j) for i, j in edges if j != 0]
    rows = np.full((max(1, len(faults) if width is None else width), N_FAULT), float(FK_NONE))
    for k, f in enumerate(faults):
        if f.kind in LINK_KINDS:
            if f.link not in link_edges:
                raise ValueError(
                    f"fault {f.kind}: link {list(f.link)} is not an AUV-to-AUV edge of the graph "
                    f"(links: {[list(e) for e in link_edges]})"
                )
            target, channel = link_edges.index(f.link), 0
        else:
            if not 1 <= f.auv <= n_auv:
                raise ValueError(f"fault {f.kind}: auv {f.auv} is not in 1..{n_auv}")
            target = f.auv - 1
            channel = CHANNELS.index(f.channel) if f.channel is not None else 0
        rows[k] = FAULT_ROW.pack(
            {
                "kind": KINDS[f.kind],
                "target": target,
                "channel": channel,
                "start": f.start,
                "end": f.end,
                "value": f.value,
            }
        )
    return rows


# --------------------------------------------------------------------------------------------
# Inside the simulation kernel (inlined into kernel.step_formation)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def actuator_faults(faults: np.ndarray, b: int, i: int, t: float, tau: np.ndarray) -> None:
    """Apply the actuator faults and ``auv_lost`` of AUV ``i`` of formation ``b`` active at
    ``t`` [s] to its applied input ``tau (3,)`` [N, N m, N m], in row order; ``faults
    (B, F, N_FAULT)`` packed by :func:`pack_faults`."""
    for f in range(faults.shape[1]):
        fk = faults[b, f, F_KIND]
        if fk < FK_AUV or int(faults[b, f, F_TARGET]) != i:
            continue
        if not (faults[b, f, F_START] <= t < faults[b, f, F_END]):
            continue
        ch = int(faults[b, f, F_CHANNEL])
        fv = faults[b, f, F_VALUE]
        if fk == FK_ACTUATOR_STUCK:
            tau[ch] = fv
        elif fk == FK_ACTUATOR_GAIN:
            tau[ch] *= fv
        elif fk == FK_ACTUATOR_LIMIT:
            tau[ch] = min(max(tau[ch], -fv), fv)
        elif fk == FK_AUV_LOST:  # thrusters off, it drifts
            for c in range(3):
                tau[c] = 0.0


@nb.njit(cache=True, inline="always")
def link_faults(
    faults: np.ndarray, b: int, lk: int, j: int, t: float, key: np.uint64, counter: np.int64
) -> tuple[bool, float]:
    """The faults of link ``lk`` (sender AUV ``j``) of formation ``b`` on a packet sent at ``t``
    [s]: ``(lost, extra delay [s])``. ``link_outage`` and a lost sender lose it, ``burst_loss``
    with its probability (the uniform draw ``counter`` of ``key``), ``delay_spike`` adds."""
    lost = False
    extra = 0.0
    for f in range(faults.shape[1]):
        fk = faults[b, f, F_KIND]
        if fk == FK_NONE or not (faults[b, f, F_START] <= t < faults[b, f, F_END]):
            continue
        tg = int(faults[b, f, F_TARGET])
        if fk == FK_AUV_LOST and tg == j:  # the sender is silent
            lost = True
        elif tg == lk:
            if fk == FK_LINK_OUTAGE:
                lost = True
            elif fk == FK_BURST_LOSS:
                if uniform(key, counter) < faults[b, f, F_VALUE]:
                    lost = True
            elif fk == FK_DELAY_SPIKE:
                extra += faults[b, f, F_VALUE]
    return lost, extra
