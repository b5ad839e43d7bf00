"""Domain randomisation of the RL environments: :class:`RandomizeSpec` (what is drawn, and from
which ranges) and :func:`draw_scenario` (one randomised variant of a scenario, from a seeded
generator). :class:`~auv_formation_env.env_core.FormationCore` draws one per formation at every
reset; ``env_core`` re-exports both names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .checks import is_count, is_nonnegative, is_tuple_of
from .communication import LossModel
from .formation import SHAPES, shape_offsets, shape_positions
from .scenario import Scenario

__all__ = ["RandomizeSpec", "draw_scenario", "BURST_P_BAD_GOOD", "BURST_MAX_RATE"]


#: Bursty losses of :class:`RandomizeSpec`: the bad state's exit probability (mean burst
#: 1 / 0.2 = 5 packets), and the largest mean rate it allows (p_good_bad = 1).
BURST_P_BAD_GOOD = 0.2
BURST_MAX_RATE = 1.0 / (1.0 + BURST_P_BAD_GOOD)


@dataclass(frozen=True)
class RandomizeSpec:
    """Domain randomisation, drawn per formation at every reset (seeded by the reset's seed).

    Attributes:
        delay: range of the mean delay of every AUV-to-AUV link [s] (each link its own);
            ``None`` keeps the scenario's delays.
        delay_amplitude: amplitude of the ``cos(pi t / 600)`` variation of the delay [s].
        loss: range of the mean packet-loss rate.
        bursty: Gilbert-Elliott bursts (mean burst 5 packets) instead of independent losses.
        current_scale: range of the multiplier of the paper's currents.
        initial_spread: initial virtual points uniform within +-spread [m] of their slots (the
            first error stays inside the funnel's 5.1 m side).
        shapes: formation shapes to draw from (slots as :func:`formation.shape_positions`);
            empty keeps the scenario's offsets.
        spacing: slot spacing [m].
        n_auv: numbers of AUVs to draw from (PettingZoo env only; a vector env keeps N).
    """

    delay: tuple[float, float] | None = (0.5, 3.0)
    delay_amplitude: float = 0.25
    loss: tuple[float, float] = (0.0, 0.3)
    bursty: bool = True
    current_scale: tuple[float, float] = (0.0, 3.0)
    initial_spread: float = 1.0
    shapes: tuple[str, ...] = SHAPES
    spacing: float = 8.0
    n_auv: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("delay", "loss", "current_scale"):
            if name == "delay" and self.delay is None:
                continue
            value = getattr(self, name)
            if not is_tuple_of(value, 2):
                raise ValueError(
                    f"randomize '{name}' must be a (low, high) pair of numbers, got {value!r}"
                )
            lo, hi = float(value[0]), float(value[1])
            if not 0.0 <= lo <= hi:
                raise ValueError(
                    f"randomize '{name}' must be a range 0 <= low <= high, got {value!r}"
                )
            object.__setattr__(self, name, (lo, hi))
        if self.loss[1] >= 1.0:
            raise ValueError("randomize 'loss' must stay below 1")
        if self.bursty and self.loss[1] > BURST_MAX_RATE:
            # the good->bad probability rate p_bg / (1 - rate) would exceed 1
            raise ValueError(
                f"randomize 'loss': with bursty=True (mean burst {1 / BURST_P_BAD_GOOD:g} "
                f"packets) the mean loss rate is at most {BURST_MAX_RATE:.4f}, got "
                f"{self.loss[1]}; use bursty=False for higher rates"
            )
        if self.delay is not None and not (
            is_nonnegative(self.delay_amplitude) and self.delay_amplitude <= self.delay[0]
        ):
            raise ValueError("randomize 'delay_amplitude' must be in [0, delay[0]]")
        if not is_nonnegative(self.initial_spread):
            raise ValueError("randomize 'initial_spread' must be >= 0 [m]")
        bad = [s for s in self.shapes if s not in SHAPES]
        if bad:
            raise ValueError(f"randomize 'shapes': unknown {bad}; allowed {list(SHAPES)}")
        if not all(is_count(n) for n in self.n_auv):
            raise ValueError("randomize 'n_auv' must hold integers >= 1")

    @property
    def max_delay(self) -> float:
        """Largest delay the spec can draw [s] (sizes the link buffers; 0 keeps the scenario's)."""
        return 0.0 if self.delay is None else self.delay[1] + self.delay_amplitude


def draw_scenario(base: Scenario, spec: RandomizeSpec, rng: np.random.Generator) -> Scenario:
    """One randomised variant of ``base`` (same graph and dt)."""
    from .communication import DelayModel, LinkConfig
    from .signals import Harmonic

    links = []
    w = math.pi / 600.0
    for (_, j), old in zip(base.graph.edges, base.links, strict=True):
        if j == 0:
            links.append(None)
            continue
        if spec.delay is None:
            tau = old.delay
        else:
            mean = rng.uniform(*spec.delay)
            amp = min(spec.delay_amplitude, mean)
            tau = DelayModel.harmonic(
                Harmonic.from_parts(bias=mean, cos=[(amp * rng.choice([-1.0, 1.0]), w, 0.0)])
            )
        rate = rng.uniform(*spec.loss)
        if rate <= 0.0:
            loss = LossModel()
        elif spec.bursty:
            # stationary rate = p_gb / (p_gb + p_bg)
            pbg = BURST_P_BAD_GOOD
            loss = LossModel(
                model="gilbert_elliott",
                p_good_bad=min(1.0, rate * pbg / (1.0 - rate)),  # 1 + rounding at the limit
                p_bad_good=pbg,
            )
        else:
            loss = LossModel(model="bernoulli", p=rate)
        period = old.period if isinstance(old, LinkConfig) else None
        links.append(LinkConfig(tau, period=period, loss=loss))
    dist = base.disturbance
    dist = replace(dist, scale=float(rng.uniform(*spec.current_scale)))
    offsets = base.offsets
    eta0 = np.array(base.eta0)
    ell = np.array([v.ell for v in base.vehicles])
    if spec.shapes:
        shape = str(rng.choice(list(spec.shapes)))
        pos = shape_positions(shape, base.n_auv, spec.spacing)
        offsets = shape_offsets(base.graph, pos)
        lead0 = base.leader(0.0)[0]
        y0 = lead0 + pos + rng.uniform(-spec.initial_spread, spec.initial_spread, pos.shape)
        eta0 = np.zeros((base.n_auv, 5))
        eta0[:, 0] = y0[:, 0] - ell
        eta0[:, 1:3] = y0[:, 1:3]
    else:
        eta0[:, :3] += rng.uniform(-spec.initial_spread, spec.initial_spread, (base.n_auv, 3))
    return base.replace(
        links=tuple(links),
        disturbance=dist,
        offsets=offsets,
        eta0=tuple(map(tuple, eta0.tolist())),
        name=f"{base.name}-randomized",
    )
