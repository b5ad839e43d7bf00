"""Actuator models, eqs. (6)-(9): hard saturation and the dead-zone-operator smooth model.

Channels, in this order everywhere: surge force ``T1`` [N], pitch moment ``T4`` [N m], yaw moment
``T5`` [N m]. The paper's limits are 100 N, 50 N m and 25 N m (Figure 2; Table 1's "25/50" label
is swapped; docs/model.md, actuators).

Dead-zone model (eqs. 7-8) with the density ``l(eps) = mu`` on ``[0, E)`` of Figure 2:

.. math::

    h(u) = \\alpha u - \\int_0^E l(\\varepsilon)\\, dz_\\varepsilon(u)\\, d\\varepsilon
         = \\mu E u - \\mu u^2 / 2 \\quad (0 \\le u \\le E), \\qquad
    h(u) = \\mu E^2 / 2 = u_{max} \\quad (u > E),

odd in ``u``, with ``alpha = mu E``. Lemma 1 fixes ``mu = 2 u_max / E^2``; the paper's
``E = 2 u_max`` gives ``alpha = 1`` on every channel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from .checks import is_positive, is_tuple_of
from .layout import PackedRow

__all__ = [
    "ActuatorParams",
    "saturate",
    "deadzone",
    "apply",
    "apply_kernel",
    "MODELS",
    "ACTUATOR_ROW",
]

#: Actuator model names and their kernel codes.
MODELS = {"saturation": 0, "deadzone": 1}
AM_SATURATION = MODELS["saturation"]
AM_DEADZONE = MODELS["deadzone"]

#: Packed actuators ``Simulation.act (B, N, N_ACT)``, one row per AUV
#: (:meth:`ActuatorParams.to_array`); channels T1, T4, T5.
ACTUATOR_ROW = PackedRow(
    "act",
    [
        ("u_max", 3, "N, N m, N m", "limits of the applied input"),
        ("horizon", 3, "N, N m, N m", "dead-zone horizons E"),
        ("alpha", 3, "-", "small-signal gains alpha = mu E (1 for saturation)"),
        ("model", 1, "code", "actuator model (actuators.MODELS)"),
    ],
)
ACT_UMAX = ACTUATOR_ROW.offset("u_max")
ACT_HORIZON = ACTUATOR_ROW.offset("horizon")
ACT_ALPHA = ACTUATOR_ROW.offset("alpha")
ACT_MODEL = ACTUATOR_ROW.offset("model")
N_ACT = ACTUATOR_ROW.width


@dataclass(frozen=True)
class ActuatorParams:
    """Limits and model of one AUV's three actuated channels.

    Attributes:
        u_max: symmetric limits ``(T1, T4, T5)`` [N, N m, N m], each > 0.
        model: ``"saturation"`` (eq. 6, the default plant) or ``"deadzone"`` (eqs. 7-8).
        horizon: the dead-zone model's density horizon ``E`` per channel, in the channel's
            unit, each > 0; ``None`` is ``2 * u_max`` (the paper's 200, 100, 50).
    """

    u_max: tuple[float, float, float] = (100.0, 50.0, 25.0)
    model: str = "saturation"
    horizon: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if not is_tuple_of(self.u_max, 3, is_positive):
            raise ValueError(
                f"actuator 'u_max' must be 3 finite limits > 0 (T1 [N], T4 [N m], T5 [N m]), "
                f"got {self.u_max!r}"
            )
        if self.model not in MODELS:
            raise ValueError(
                f"actuator 'model' must be one of {sorted(MODELS)}, got {self.model!r}"
            )
        u_max = tuple(float(v) for v in self.u_max)
        horizon = tuple(2.0 * v for v in u_max) if self.horizon is None else self.horizon
        if not is_tuple_of(horizon, 3, is_positive):
            raise ValueError(
                f"actuator 'horizon' must be 3 finite numbers > 0, got {self.horizon!r}"
            )
        object.__setattr__(self, "u_max", u_max)
        object.__setattr__(self, "horizon", tuple(float(v) for v in horizon))

    @classmethod
    def paper(cls) -> ActuatorParams:
        """The paper's limits with hard saturation."""
        return cls()

    @property
    def mu(self) -> np.ndarray:
        """Dead-zone density ``mu = 2 u_max / E^2`` per channel ``(3,)`` (Lemma 1)."""
        return 2.0 * np.asarray(self.u_max) / np.asarray(self.horizon) ** 2

    @property
    def alpha(self) -> np.ndarray:
        """Small-signal gain ``alpha = mu E`` per channel ``(3,)``; 1 for saturation."""
        if self.model == "saturation":
            return np.ones(3)
        return self.mu * np.asarray(self.horizon)

    def to_array(self) -> np.ndarray:
        """Packed row ``(N_ACT,)``: ``[u_max(3), E(3), alpha(3), model code]``
        (:data:`ACTUATOR_ROW`)."""
        return ACTUATOR_ROW.pack(
            {
                "u_max": self.u_max,
                "horizon": self.horizon,
                "alpha": self.alpha,
                "model": MODELS[self.model],
            }
        )

    def to_dict(self) -> dict:
        """Plain dict (for TOML/JSON)."""
        return {"u_max": list(self.u_max), "model": self.model, "horizon": list(self.horizon)}


def saturate(u: np.ndarray, u_max: Sequence[float] | np.ndarray) -> np.ndarray:
    """Hard saturation, eq. (6): ``clip(u, -u_max, u_max)`` per channel ``(..., 3)``."""
    u_max = np.asarray(u_max, dtype=float)
    return np.clip(np.asarray(u, dtype=float), -u_max, u_max)


def deadzone(
    u: np.ndarray, u_max: Sequence[float] | np.ndarray, horizon: Sequence[float] | np.ndarray
) -> np.ndarray:
    """Dead-zone-operator model ``h(u)``, eqs. (7)-(8), per channel ``(..., 3)``."""
    u = np.asarray(u, dtype=float)
    e = np.asarray(horizon, dtype=float)
    um = np.asarray(u_max, dtype=float)
    mu = 2.0 * um / e**2
    a = np.minimum(np.abs(u), e)
    # Exactly u_max from E on, and never above it: in floating point, mu E a - mu a^2 / 2 can
    # miss u_max = mu E^2 / 2 by an ulp either way.
    h = np.where(a >= e, um, np.minimum(mu * e * a - 0.5 * mu * a**2, um))
    return np.sign(u) * h


def apply(u: np.ndarray, params: ActuatorParams) -> np.ndarray:
    """The applied force of the chosen model for commands ``u (..., 3)``."""
    if params.model == "saturation":
        return saturate(u, params.u_max)
    return deadzone(u, params.u_max, params.horizon)


@nb.njit(cache=True, inline="always")
def apply_kernel(u: np.ndarray, act: np.ndarray, b: int, i: int, out: np.ndarray) -> None:
    """Compiled actuator model (the simulation kernel's) for AUV ``i`` of formation ``b``:
    command ``u (3,)`` to applied ``out (3,)`` [N, N m, N m], with the packed actuators
    ``act (B, N, N_ACT)`` (whole array and indices: a view costs reference counting in the
    kernel). The twin of :func:`apply` (tests tie them); ``|out| <= u_max`` always."""
    model = act[b, i, ACT_MODEL]
    for c in range(3):
        um = act[b, i, ACT_UMAX + c]
        if model == AM_SATURATION:
            out[c] = min(max(u[c], -um), um)
        else:
            e = act[b, i, ACT_HORIZON + c]
            mu = 2.0 * um / (e * e)
            a = min(abs(u[c]), e)
            # Exactly u_max from E on, never above it (rounding), as in deadzone().
            h = um if a >= e else min(mu * e * a - 0.5 * mu * a * a, um)
            out[c] = h if u[c] >= 0.0 else -h
