"""Harmonic time signals: the common form of the paper's leader, offsets, delays and currents.

Every deterministic time function in the paper's Section 5 is of the form

.. math::

    s(t) = b + k\\,t + \\sum_m a_m \\cos(\\omega_m t + \\phi_m)

(the leader trajectory, the offsets :math:`d_{ij}(t)`, the delays :math:`\\tau_{ij}(t)` and the
current :math:`\\Delta_i(t)`). :class:`Harmonic` holds one such scalar signal; a group of them
packs into one float64 array that the compiled kernels evaluate, so scenarios with different
signals share one compiled loop.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from .checks import is_real, is_tuple_of
from .layout import PackedRow

__all__ = ["Harmonic", "pack_signals", "eval_packed", "signal_row"]


@dataclass(frozen=True)
class Harmonic:
    """Scalar signal ``bias + slope * t + sum(amp * cos(omega * t + phase))``.

    Attributes:
        bias: constant part, in the signal's unit.
        slope: linear rate, in the signal's unit per second.
        terms: tuple of ``(amp, omega, phase)``: amplitude in the signal's unit, angular
            frequency in rad/s, phase in rad. A sine term ``a sin(w t + p)`` is
            ``(a, w, p - pi/2)``; see :meth:`from_parts`.
    """

    bias: float = 0.0
    slope: float = 0.0
    terms: tuple[tuple[float, float, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for term in self.terms:
            if not is_tuple_of(term, 3):
                raise ValueError(
                    f"a harmonic term is (amp, omega, phase), 3 finite numbers, got {term!r}"
                )
        if not (is_real(self.bias) and is_real(self.slope)):
            raise ValueError(
                f"harmonic signal: bias and slope must be finite numbers, got "
                f"{self.bias!r}, {self.slope!r}"
            )
        terms = tuple(tuple(float(v) for v in term) for term in self.terms)
        object.__setattr__(self, "bias", float(self.bias))
        object.__setattr__(self, "slope", float(self.slope))
        object.__setattr__(self, "terms", terms)

    @classmethod
    def constant(cls, value: float) -> Harmonic:
        """A constant signal."""
        return cls(bias=float(value))

    @classmethod
    def from_parts(
        cls,
        bias: float = 0.0,
        slope: float = 0.0,
        cos: Iterable[Sequence[float]] = (),
        sin: Iterable[Sequence[float]] = (),
    ) -> Harmonic:
        """Build from cosine and sine terms, each ``(amp, omega, phase)``."""
        terms = [tuple(float(v) for v in term) for term in cos]
        for term in sin:
            a, w, p = (float(v) for v in term)
            terms.append((a, w, p - math.pi / 2.0))
        return cls(bias=bias, slope=slope, terms=tuple(terms))  # type: ignore[arg-type]

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        """Value at time ``t`` [s] (scalar or array)."""
        t = np.asarray(t, dtype=float)
        out = self.bias + self.slope * t
        for a, w, p in self.terms:
            out = out + a * np.cos(w * t + p)
        return out if out.ndim else float(out)

    def rate(self, t: float | np.ndarray) -> float | np.ndarray:
        """Time derivative at ``t`` [unit/s]."""
        t = np.asarray(t, dtype=float)
        out = self.slope + 0.0 * t
        for a, w, p in self.terms:
            out = out - a * w * np.sin(w * t + p)
        return out if out.ndim else float(out)

    @property
    def n_terms(self) -> int:
        """Number of harmonic terms."""
        return len(self.terms)


def pack_signals(signals: Sequence[Harmonic], n_terms: int | None = None) -> np.ndarray:
    """Pack scalar signals into a float64 array ``(S, 2 + 3K)`` for the kernels.

    Row layout: ``[bias, slope, amp_1, omega_1, phase_1, ..., amp_K, omega_K, phase_K]``, unused
    terms zero. ``K`` is ``n_terms`` or the largest term count.
    """
    k = max((s.n_terms for s in signals), default=0) if n_terms is None else n_terms
    out = np.zeros((len(signals), 2 + 3 * k))
    for row, s in enumerate(signals):
        out[row, 0] = s.bias
        out[row, 1] = s.slope
        for m, term in enumerate(s.terms):
            out[row, 2 + 3 * m : 5 + 3 * m] = term
    return out


def signal_row(n_terms: int) -> PackedRow:
    """The layout of a packed signal row ``(2 + 3K,)`` of ``K = n_terms`` terms
    (:func:`pack_signals`): ``bias``, ``slope`` and ``terms (K, 3)`` = amplitude, angular
    frequency [rad/s], phase [rad] per term."""
    return PackedRow(
        "signal",
        [
            ("bias", 1, "signal's", "constant part"),
            ("slope", 1, "signal's / s", "linear rate"),
            ("terms", (int(n_terms), 3), "signal's, rad/s, rad", "amplitude, omega, phase"),
        ],
    )


@nb.njit(cache=True, inline="always")
def sig_value(row: np.ndarray, t: float) -> float:
    """Value of one packed signal row at time ``t``."""
    v = row[0] + row[1] * t
    for m in range((row.shape[0] - 2) // 3):
        a = row[2 + 3 * m]
        if a != 0.0:
            v += a * math.cos(row[3 + 3 * m] * t + row[4 + 3 * m])
    return v


@nb.njit(cache=True, inline="always")
def sig_value_rate(row: np.ndarray, t: float) -> tuple[float, float]:
    """Value and time derivative of one packed signal row at time ``t``."""
    v = row[0] + row[1] * t
    dv = row[1]
    for m in range((row.shape[0] - 2) // 3):
        a = row[2 + 3 * m]
        if a != 0.0:
            w = row[3 + 3 * m]
            arg = w * t + row[4 + 3 * m]
            v += a * math.cos(arg)
            dv -= a * w * math.sin(arg)
    return v, dv


def eval_packed(packed: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate packed signals ``(..., 2 + 3K)`` at ``t``: values and rates, each ``(...)``."""
    packed = np.asarray(packed, dtype=float)
    bias, slope, terms = packed[..., 0], packed[..., 1], packed[..., 2:]
    terms = terms.reshape(*terms.shape[:-1], -1, 3)
    arg = terms[..., 1] * t + terms[..., 2]
    value = bias + slope * t + np.sum(terms[..., 0] * np.cos(arg), axis=-1)
    rate = slope - np.sum(terms[..., 0] * terms[..., 1] * np.sin(arg), axis=-1)
    return value, rate
