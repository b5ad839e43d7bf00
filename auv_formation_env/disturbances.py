"""External disturbances ``Delta_i`` (eq. 2): ocean-current forces in the body frame.

``Delta = scale * (h(t) + f(t)) + g_t`` per AUV and channel ``[N, N, N, N m, N m]``:

* ``h(t)``: five :class:`~auv_formation_env.signals.Harmonic` signals (the paper's profile, a
  constant, or any sum of sinusoids), the same for every AUV;
* ``f(t)``: an optional user function ``f(t) -> (5,) or (N, 5)``, tabulated on the step grid;
* ``g_t``: an optional first-order Gauss-Markov process per AUV and channel, seeded, with
  stationary standard deviation ``gm_sigma`` and correlation time ``gm_tau``, discretised
  exactly: ``g_{k+1} = g_k e^{-dt/T} + sigma sqrt(1 - e^{-2 dt/T}) n_k``, ``g_0 ~ N(0, sigma^2)``.

The disturbance is held constant over each simulation step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from .checks import is_nonnegative, is_positive, is_tuple_of
from .layout import PackedRow
from .rng import normal_pair
from .signals import Harmonic, pack_signals, sig_value

__all__ = [
    "Disturbance",
    "paper_disturbance",
    "current",
    "force",
    "gm_coefficients",
    "gm_step",
    "GM_ROW",
]

#: Packed Gauss-Markov parameters per formation ``(N_GM,)``: the 5 stationary standard deviations,
#: then the correlation time (:meth:`Disturbance.gm_packed`).
GM_ROW = PackedRow(
    "gm",
    [
        ("sigma", 5, "N, N m", "stationary standard deviation per channel (surge ... yaw)"),
        ("tau", 1, "s", "correlation time"),
    ],
)
GM_SIGMA = GM_ROW.offset("sigma")
GM_TAU = GM_ROW.offset("tau")
N_GM = GM_ROW.width
#: Standard normal draws per AUV and step of the Gauss-Markov part (5 used, from 3 pairs).
GM_DRAWS = 6


def _paper_channels() -> tuple[Harmonic, ...]:
    w50, w10, w100 = math.pi / 50.0, math.pi / 10.0, math.pi / 100.0
    return (
        Harmonic.from_parts(bias=1.3, sin=[(2.0, w50, 0.0)]),
        Harmonic.from_parts(bias=-0.9, sin=[(2.0, w50, 0.0)]),
        Harmonic.from_parts(cos=[(0.5, w10, 0.0)]),
        Harmonic.from_parts(cos=[(1.0, w10, 0.0)]),
        Harmonic.from_parts(sin=[(-1.0, w50, math.pi / 3.0), (-4.0, w100, 0.0)]),
    )


@dataclass(frozen=True)
class Disturbance:
    """Body-frame disturbance model, shared by the AUVs of a formation.

    Attributes:
        channels: five harmonic signals (surge, sway, heave [N]; pitch, yaw [N m]).
        scale: multiplier of the deterministic part (e.g. 3.0 for "currents 3x stronger").
        gm_sigma: stationary std of the Gauss-Markov part per channel ``(5,)`` [N, N m]; zeros
            switch it off.
        gm_tau: Gauss-Markov correlation time [s], > 0.
        function: optional ``f(t) -> (5,) or (N, 5)`` [N, N m], tabulated on the step grid.
    """

    channels: tuple[Harmonic, ...] = field(
        default_factory=lambda: tuple(Harmonic() for _ in range(5))
    )
    scale: float = 1.0
    gm_sigma: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    gm_tau: float = 30.0
    function: Callable[[float], np.ndarray] | None = None

    def __post_init__(self) -> None:
        channels = tuple(self.channels)
        if len(channels) != 5 or not all(isinstance(c, Harmonic) for c in channels):
            raise ValueError("disturbance 'channels' must be 5 Harmonic signals")
        object.__setattr__(self, "channels", channels)
        if not is_nonnegative(self.scale):
            raise ValueError(
                f"disturbance 'scale' must be a finite number >= 0, got {self.scale!r}"
            )
        if not is_tuple_of(self.gm_sigma, 5, is_nonnegative):
            raise ValueError(
                f"disturbance 'gm_sigma' must be 5 finite numbers >= 0, got {self.gm_sigma!r}"
            )
        object.__setattr__(self, "gm_sigma", tuple(float(v) for v in self.gm_sigma))
        if not is_positive(self.gm_tau):
            raise ValueError(f"disturbance 'gm_tau' must be > 0 [s], got {self.gm_tau!r}")
        if self.function is not None and not callable(self.function):
            raise ValueError("disturbance 'function' must be callable f(t) -> (5,) or (N, 5)")

    @classmethod
    def paper(cls) -> Disturbance:
        """The paper's profile (Section 5)."""
        return cls(channels=_paper_channels())

    @classmethod
    def constant(cls, values: Sequence[float]) -> Disturbance:
        """A constant force ``(5,)`` [N, N, N, N m, N m]."""
        if len(values) != 5:
            raise ValueError(f"a constant disturbance has 5 channels, got {values!r}")
        return cls(channels=tuple(Harmonic.constant(v) for v in values))

    @classmethod
    def none(cls) -> Disturbance:
        """No disturbance."""
        return cls()

    def deterministic(self, t: float | np.ndarray) -> np.ndarray:
        """``scale * h(t)`` ``(..., 5)`` (without the user function and the random part)."""
        t = np.asarray(t, dtype=float)
        return self.scale * np.stack([np.asarray(c(t)) + 0.0 * t for c in self.channels], axis=-1)

    def packed(self) -> np.ndarray:
        """Packed channel signals ``(5, 2 + 3K)``."""
        return pack_signals(self.channels)

    def gm_packed(self) -> np.ndarray:
        """Packed Gauss-Markov parameters ``(N_GM,)`` (:data:`GM_ROW`)."""
        return GM_ROW.pack({"sigma": self.gm_sigma, "tau": self.gm_tau})

    @property
    def has_random(self) -> bool:
        """True when the Gauss-Markov part is on."""
        return any(v > 0.0 for v in self.gm_sigma)


def paper_disturbance() -> Disturbance:
    """The paper's disturbance profile."""
    return Disturbance.paper()


# --------------------------------------------------------------------------------------------
# Inside the simulation kernel (inlined into kernel.step_formation)
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def current(dsig: np.ndarray, dscale: np.ndarray, b: int, t: float, out: np.ndarray) -> None:
    """The harmonic part ``scale * h(t)`` ``out (5,)`` [N, N m] of formation ``b`` (the same for
    its AUVs): the packed channels ``dsig (B, 5, 2 + 3K)`` and scales ``dscale (B,)``; the twin
    of :meth:`Disturbance.deterministic`."""
    for c in range(5):
        out[c] = dscale[b] * sig_value(dsig[b, c], t)


@nb.njit(cache=True, inline="always")
def force(
    base: np.ndarray,
    gm_state: np.ndarray,
    tab: np.ndarray,
    use_tab: bool,
    row: int,
    b: int,
    i: int,
    out: np.ndarray,
) -> None:
    """``Delta_i`` ``out (5,)`` [N, N m] of AUV ``i`` of formation ``b`` over a step: the harmonic
    part ``base (5,)``, the Gauss-Markov state ``gm_state (B, N, 5)`` and, ``use_tab``, row
    ``row`` of the tabulated user function ``tab (T, N, 5)``."""
    for c in range(5):
        out[c] = base[c] + gm_state[b, i, c]
        if use_tab:
            out[c] += tab[row, i, c]


@nb.njit(cache=True, inline="always")
def gm_coefficients(gm: np.ndarray, b: int, dt: float) -> tuple[bool, float, float]:
    """``(on, phi, kick)`` of formation ``b``'s Gauss-Markov currents over a step ``dt`` [s]:
    ``phi = exp(-dt / T)``, ``kick = sqrt(1 - phi^2)``; ``on`` is False (and the state stays 0)
    when every intensity of ``gm (B, N_GM)`` is zero."""
    on = gm[b, GM_TAU] > 0.0 and (
        gm[b, GM_SIGMA] != 0.0
        or gm[b, GM_SIGMA + 1] != 0.0
        or gm[b, GM_SIGMA + 2] != 0.0
        or gm[b, GM_SIGMA + 3] != 0.0
        or gm[b, GM_SIGMA + 4] != 0.0
    )
    phi = math.exp(-dt / gm[b, GM_TAU]) if on else 0.0
    kick = math.sqrt(max(0.0, 1.0 - phi * phi))
    return on, phi, kick


@nb.njit(cache=True, inline="always")
def gm_step(
    gm_state: np.ndarray,
    gm: np.ndarray,
    key: np.uint64,
    b: int,
    i: int,
    k: int,
    n_auv: int,
    phi: float,
    kick: float,
) -> None:
    """One exact step of the Ornstein-Uhlenbeck currents ``gm_state[b, i] (5,)`` of AUV ``i``:
    ``g <- phi g + sigma kick n`` with the standard normals of draws ``GM_DRAWS (k N + i)`` on
    of the formation's ``key`` (counter-based: the same in any batch)."""
    base = (np.int64(k) * n_auv + i) * GM_DRAWS
    z0, z1 = normal_pair(key, base)
    z2, z3 = normal_pair(key, base + 2)
    z4, _ = normal_pair(key, base + 4)
    zs = (z0, z1, z2, z3, z4)
    for c in range(5):
        gm_state[b, i, c] = phi * gm_state[b, i, c] + gm[b, GM_SIGMA + c] * kick * zs[c]
