"""Scenarios: everything a run needs, as one frozen object, and its TOML file format.

A :class:`Scenario` holds the fleet (vehicle and actuator parameters per AUV), the initial
states, the leader trajectory, the graph with one offset ``d_ij(t)`` and one link model per edge,
the disturbance, the horizon, the step and the seed. Files are its serialisation
(:func:`load`, :func:`loads`, :meth:`Scenario.to_toml`); docs/scenarios.md documents the
format. Every malformed input raises :class:`ScenarioError`, whose message names the key and what
is allowed.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from . import atomic
from .actuators import MODELS as ACTUATOR_MODELS
from .actuators import ActuatorParams
from .checks import is_positive
from .communication import DELAY_MODELS, LOSS_MODELS, DelayModel, LinkConfig, LossModel
from .disturbances import Disturbance
from .dynamics import VehicleParams
from .formation import (
    SHAPES,
    Graph,
    Trajectory,
    paper_graph,
    paper_leader,
    paper_offsets,
    shape_offsets,
    shape_positions,
)
from .signals import Harmonic

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "Scenario",
    "ScenarioError",
    "ScenarioWarning",
    "load",
    "loads",
    "paper",
    "builtin",
    "BUILTIN",
]

CHANNELS = ("surge", "sway", "heave", "pitch", "yaw")
AXES = ("x", "y", "z")

#: Bounds of a meaningful initial state (beyond them a run is numerically or physically
#: meaningless: at eta0 = 1e300 the IAE is 9e300): positions [m], yaw [rad], linear speeds
#: [m/s] (an AUV makes 1-3 m/s), angular rates [rad/s].
MAX_POSITION = 1e6
MAX_YAW = 1e3
MAX_SPEED = 20.0
MAX_RATE = 10.0
#: Largest scenario seed (formation b of a batch uses seed + b, kept in an int64).
MAX_SEED = 2**62
#: Largest scenario file read [bytes] (a 2000-AUV file is about 1 MB).
MAX_FILE_BYTES = 16 * 2**20


class ScenarioError(ValueError):
    """A malformed scenario: the message names the key and what is allowed."""


class ScenarioWarning(UserWarning):
    """A valid but probably meaningless scenario (for example a link whose every message
    arrives after the horizon)."""


@dataclass(frozen=True)
class Scenario:
    """A complete formation scenario.

    Attributes:
        name: a short identifier.
        graph: the communication :class:`~auv_formation_env.formation.Graph` (leader = node 0).
        eta0: initial ``[x, y, z, theta, psi]`` per AUV, ``N`` rows [m, m, m, rad, rad], NED.
        nu0: initial ``[u, v, w, q, r]`` per AUV, ``N`` rows [m/s, rad/s], body frame.
        vehicles: :class:`~auv_formation_env.dynamics.VehicleParams` per AUV.
        actuators: :class:`~auv_formation_env.actuators.ActuatorParams` per AUV.
        leader: the leader's virtual-point trajectory ``y_0(t)`` [m].
        offsets: desired offset ``d_ij(t)`` [m] per edge of ``graph`` (same order).
        links: :class:`~auv_formation_env.communication.LinkConfig` per edge; ``None`` for edges
            from the leader (exact: its trajectory is on board).
        disturbance: the :class:`~auv_formation_env.disturbances.Disturbance`.
        horizon: duration [s], > 0.
        dt: simulation step [s], > 0 (physics, controller and link clock).
        seed: base seed of the random parts (losses, jitter, Gauss-Markov currents), >= 0.
        faults: :class:`~auv_formation_env.faults.Fault` injections (default none).
    """

    name: str
    graph: Graph
    eta0: tuple[tuple[float, ...], ...]
    nu0: tuple[tuple[float, ...], ...]
    vehicles: tuple[VehicleParams, ...]
    actuators: tuple[ActuatorParams, ...]
    leader: Trajectory
    offsets: tuple[Trajectory, ...]
    links: tuple[LinkConfig | None, ...]
    disturbance: Disturbance = field(default_factory=Disturbance.paper)
    horizon: float = 300.0
    dt: float = 0.01
    seed: int = 0
    faults: tuple = ()

    def __post_init__(self) -> None:
        n = self.graph.n_auv
        eta0 = _matrix(self.eta0, n, 5, "eta0")
        nu0 = _matrix(self.nu0, n, 5, "nu0")
        if np.any(np.abs(eta0[:, 3]) >= math.pi / 2 - 1e-6):
            raise ScenarioError("scenario key 'eta0': pitch must be inside (-pi/2, pi/2) [rad]")
        object.__setattr__(self, "eta0", tuple(map(tuple, eta0.tolist())))
        object.__setattr__(self, "nu0", tuple(map(tuple, nu0.tolist())))
        for key, seq, typ in (
            ("vehicles", self.vehicles, VehicleParams),
            ("actuators", self.actuators, ActuatorParams),
        ):
            seq = tuple(seq)
            if len(seq) != n or not all(isinstance(v, typ) for v in seq):
                raise ScenarioError(f"scenario key '{key}': needs {n} {typ.__name__} (one per AUV)")
            object.__setattr__(self, key, seq)
        n_edges = len(self.graph.edges)
        offsets, links = tuple(self.offsets), tuple(self.links)
        if len(offsets) != n_edges or not all(isinstance(o, Trajectory) for o in offsets):
            raise ScenarioError(
                f"scenario key 'offsets': needs {n_edges} trajectories (one per edge)"
            )
        if len(links) != n_edges:
            raise ScenarioError(f"scenario key 'links': needs {n_edges} entries (one per edge)")
        for (i, j), link in zip(self.graph.edges, links, strict=True):
            if j == 0 and link is not None:
                raise ScenarioError(
                    f"scenario key 'links': the edge {i} <- 0 is from the leader, which is exact; "
                    "it takes no link model"
                )
            if j != 0 and not isinstance(link, LinkConfig):
                raise ScenarioError(f"scenario key 'links': the edge {i} <- {j} needs a LinkConfig")
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "links", links)
        if not isinstance(self.leader, Trajectory):
            raise ScenarioError("scenario key 'leader': must be a Trajectory")
        if not isinstance(self.disturbance, Disturbance):
            raise ScenarioError("scenario key 'disturbance': must be a Disturbance")
        for key in ("horizon", "dt"):
            v = getattr(self, key)
            if not is_positive(v):
                raise ScenarioError(
                    f"scenario key '{key}': must be a finite number > 0 [s], got {v!r}"
                )
            object.__setattr__(self, key, float(v))
        if self.dt > self.horizon:
            raise ScenarioError(f"scenario key 'dt': {self.dt} s is longer than the horizon")
        if not 1e-5 <= self.dt <= 1.0:
            raise ScenarioError(f"scenario key 'dt': must be in [1e-5, 1] s, got {self.dt!r}")
        if self.horizon / self.dt > 1e10:
            raise ScenarioError(
                f"scenario keys 'horizon'/'dt': {self.horizon / self.dt:.3g} steps; at most 1e10"
            )
        if (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, (int, np.integer))
            or not 0 <= self.seed < MAX_SEED
        ):
            raise ScenarioError(
                f"scenario key 'seed': must be an integer in [0, 2**62), got {self.seed!r}"
            )
        object.__setattr__(self, "seed", int(self.seed))
        _check_initial_state(eta0, nu0)
        from .faults import Fault, pack_faults

        faults = tuple(self.faults)
        if not all(isinstance(f, Fault) for f in faults):
            raise ScenarioError("scenario key 'faults': needs Fault objects")
        try:
            pack_faults(faults, self.graph.edges, n)
        except ValueError as exc:
            raise ScenarioError(f"scenario key 'faults': {exc}") from exc
        object.__setattr__(self, "faults", faults)
        self._check_meaningful(eta0)

    def _check_meaningful(self, eta0: np.ndarray) -> None:
        """Refuse (or warn about) inputs that are valid one by one but meaningless together:
        a ``max_delay`` below the link's own largest delay (every packet beyond it is dropped:
        ``max_delay = 0`` on a 1.25-1.75 s link dropped them all), a message period shorter
        than the step, faults that start at or after the horizon, stuck values or limits
        beyond the actuator's own limit (:func:`warn_unreachable` warns about the
        horizon-dependent ones)."""
        from .faults import CHANNELS as FAULT_CHANNELS

        for k, ((i, j), link) in enumerate(zip(self.graph.edges, self.links, strict=True)):
            if link is None:
                continue
            key = f"links[{k}]"
            d = link.delay
            if d.model == "acoustic":
                r0 = float(np.linalg.norm(eta0[i - 1, :3] - eta0[j - 1, :3]))
                low = d.processing + r0 / d.sound_speed
                high = low + d.jitter
                natural = f"{high:.6g} s at t = 0 (range {r0:.4g} m / {d.sound_speed:g} m/s"
                natural += f" + processing {d.processing:g} s + jitter {d.jitter:g} s)"
            else:
                amp = sum(abs(a) for a, _, _ in d.signal.terms)
                low, high = d.signal.bias - amp, d.signal.bias + amp
                natural = f"{high:.6g} s"
            if d.max_delay is not None and d.max_delay < high - 1e-12:
                raise ScenarioError(
                    f"scenario key '{key}.delay.max_delay': {d.max_delay:g} s is below the "
                    f"link's largest delay {natural}; every packet delayed longer is dropped. "
                    f"Allowed: max_delay >= {high:.6g} s (or omit it)"
                )
            if link.period is not None and link.period < self.dt * (1 - 1e-9):
                raise ScenarioError(
                    f"scenario key '{key}.period': {link.period:g} s is shorter than the step "
                    f"dt = {self.dt:g} s (a link sends at most once per step); allowed: "
                    f">= {self.dt:g} s, or omit it to send every step"
                )
        for k, f in enumerate(self.faults):
            key = f"faults[{k}]"
            if f.start >= self.horizon:
                raise ScenarioError(
                    f"scenario key '{key}.start': {f.start:g} s is at or after the horizon "
                    f"{self.horizon:g} s, so the {f.kind} fault never acts; allowed: start < "
                    "horizon"
                )
            if f.kind in ("actuator_stuck", "actuator_limit"):
                c = FAULT_CHANNELS.index(f.channel)
                lim = self.actuators[int(f.auv) - 1].u_max[c]
                if abs(f.value) > lim:
                    what = "stuck value" if f.kind == "actuator_stuck" else "limit"
                    raise ScenarioError(
                        f"scenario key '{key}.value': a {what} of {f.value:g} on {f.channel} of "
                        f"AUV {f.auv} is beyond its actuator's limit {lim:g} (u_max); allowed: "
                        f"|value| <= {lim:g}"
                    )

    @property
    def n_auv(self) -> int:
        """Number of AUVs ``N``."""
        return self.graph.n_auv

    @property
    def n_steps(self) -> int:
        """Number of steps ``round(horizon / dt)``."""
        return int(round(self.horizon / self.dt))

    def initial_state(self) -> np.ndarray:
        """``[eta0, nu0]`` ``(N, 10)``."""
        return np.hstack([np.asarray(self.eta0), np.asarray(self.nu0)])

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ScenarioError(f"unknown scenario field(s) {sorted(unknown)}")
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """The scenario as the dict of its TOML file. Python-function trajectories or
        disturbances cannot be serialised and raise :class:`ScenarioError`."""
        if not self.leader.is_harmonic or not all(o.is_harmonic for o in self.offsets):
            raise ScenarioError("a scenario with Python-function trajectories cannot be saved")
        if self.disturbance.function is not None:
            raise ScenarioError("a scenario with a Python-function disturbance cannot be saved")
        default_v = self.vehicles[0]
        default_a = self.actuators[0]
        d: dict[str, Any] = {
            "name": self.name,
            "dt": self.dt,
            "horizon": self.horizon,
            "seed": self.seed,
            "vehicle": _vehicle_dict(default_v),
            "actuator": default_a.to_dict(),
        }
        auvs = []
        for k in range(self.n_auv):
            entry: dict[str, Any] = {"eta0": list(self.eta0[k]), "nu0": list(self.nu0[k])}
            if self.vehicles[k] != default_v:
                entry["vehicle"] = _vehicle_dict(self.vehicles[k])
            if self.actuators[k] != default_a:
                entry["actuator"] = self.actuators[k].to_dict()
            auvs.append(entry)
        d["auv"] = auvs
        d["leader"] = {ax: _harmonic_dict(h) for ax, h in zip(AXES, self.leader.axes, strict=True)}
        links = []
        for (i, j), off, link in zip(self.graph.edges, self.offsets, self.links, strict=True):
            entry = {
                "to": i,
                "from": j,
                "offset": {ax: _harmonic_dict(h) for ax, h in zip(AXES, off.axes, strict=True)},
            }
            if link is not None:
                entry.update(link.to_dict())
            links.append(entry)
        d["links"] = links
        dist = self.disturbance
        dd: dict[str, Any] = {
            ch: _harmonic_dict(h) for ch, h in zip(CHANNELS, dist.channels, strict=True)
        }
        dd.update({"scale": dist.scale, "gm_sigma": list(dist.gm_sigma), "gm_tau": dist.gm_tau})
        d["disturbance"] = dd
        if self.faults:
            d["faults"] = [f.to_dict() for f in self.faults]
        return d

    def to_toml(self) -> str:
        """The scenario as TOML text (loads back equal with :func:`loads`)."""
        import tomli_w

        return tomli_w.dumps(self.to_dict())

    def save(self, path: str | Path) -> None:
        """Write the scenario to a TOML file."""
        atomic.write_text(path, self.to_toml())


# ----------------------------------------------------------------------------- validation helpers


def _matrix(value: Any, n: int, m: int, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"scenario key '{key}': must be {n} rows of {m} numbers") from exc
    if arr.shape != (n, m):
        raise ScenarioError(
            f"scenario key '{key}': must be {n} rows of {m} numbers, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"scenario key '{key}': contains NaN or inf")
    return arr


def _check_initial_state(eta0: np.ndarray, nu0: np.ndarray, key: str | None = None) -> None:
    """Refuse an initial state beyond :data:`MAX_POSITION`, :data:`MAX_YAW`,
    :data:`MAX_SPEED`, :data:`MAX_RATE` (``eta0``, ``nu0`` ``(N, 5)``)."""
    checks = (
        ("eta0", eta0[:, :3], MAX_POSITION, "positions [m]"),
        ("eta0", eta0[:, 4:5], MAX_YAW, "yaw [rad]"),
        ("nu0", nu0[:, :3], MAX_SPEED, "speeds u, v, w [m/s]"),
        ("nu0", nu0[:, 3:], MAX_RATE, "rates q, r [rad/s]"),
    )
    for name, block, bound, what in checks:
        bad = np.argwhere(np.abs(block) > bound)
        if bad.size:
            row = int(bad[0, 0])
            where = f"{key}.{name}" if key else f"{name}' row {row} ('auv[{row}].{name}"
            raise ScenarioError(
                f"scenario key '{where}': {what} must be within +-{bound:g}, got "
                f"{block[row].tolist()}"
            )


def warn_unreachable(sc: Scenario, stacklevel: int = 3) -> None:
    """Warn (:class:`ScenarioWarning`) about links none of whose messages sent during the run
    arrive by the horizon: the shortest delay or the message period is not below it (a delay
    of 1000 s on a 5 s horizon, a period of 1e6 s). Checked when a file is loaded, not when a
    horizon is overridden (short test runs of a 300 s scenario are meant)."""
    import warnings

    for k, ((i, j), link) in enumerate(zip(sc.graph.edges, sc.links, strict=True)):
        if link is None:
            continue
        d = link.delay
        if d.model == "acoustic":
            r0 = float(np.linalg.norm(np.subtract(sc.eta0[i - 1][:3], sc.eta0[j - 1][:3])))
            low = d.processing + r0 / d.sound_speed
        else:
            low = d.signal.bias - sum(abs(a) for a, _, _ in d.signal.terms)
        if low >= sc.horizon:
            warnings.warn(
                f"scenario key 'links[{k}].delay': its shortest delay {low:.6g} s is not below "
                f"the horizon {sc.horizon:g} s: no message sent during the run arrives "
                f"(link {i} <- {j})",
                ScenarioWarning,
                stacklevel=stacklevel,
            )
        if link.period is not None and link.period >= sc.horizon:
            warnings.warn(
                f"scenario key 'links[{k}].period': {link.period:g} s is not below the horizon "
                f"{sc.horizon:g} s: the link sends once in the run (link {i} <- {j})",
                ScenarioWarning,
                stacklevel=stacklevel,
            )


def _number(value: Any, key: str, low: float | None = None, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(
            f"scenario key '{key}': must be a number, got {type(value).__name__} {value!r}"
        )
    try:
        v = float(value)
    except OverflowError:
        raise ScenarioError(
            f"scenario key '{key}': {len(str(abs(value)))}-digit integer is beyond any float "
            "(at most about 1.8e308)"
        ) from None
    if not math.isfinite(v):
        raise ScenarioError(f"scenario key '{key}': must be finite, got {value!r}")
    if low is not None and (v <= low if strict else v < low):
        rel = ">" if strict else ">="
        raise ScenarioError(f"scenario key '{key}': must be {rel} {low}, got {value!r}")
    return v


def _vector(value: Any, n: int, key: str) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ScenarioError(f"scenario key '{key}': must be a list of {n} numbers, got {value!r}")
    return [_number(v, f"{key}[{k}]") for k, v in enumerate(value)]


def _table(value: Any, key: str, allowed: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(f"scenario key '{key}': must be a table, got {type(value).__name__}")
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise ScenarioError(
            f"scenario key '{key}': unknown key(s) {unknown}; allowed: {sorted(allowed)}"
        )
    return value


def _terms(value: Any, key: str) -> list[tuple[float, float, float]]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(f"scenario key '{key}': must be a list of [amp, omega, phase]")
    return [tuple(_vector(t, 3, f"{key}[{k}]")) for k, t in enumerate(value)]  # type: ignore[misc]


def _harmonic(value: Any, key: str) -> Harmonic:
    """A number (constant) or a table ``{bias, slope, cos = [[a, w, p]], sin = [[a, w, p]]}``."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return Harmonic.constant(_number(value, key))
    t = _table(value, key, ("bias", "slope", "cos", "sin"))
    return Harmonic.from_parts(
        bias=_number(t.get("bias", 0.0), f"{key}.bias"),
        slope=_number(t.get("slope", 0.0), f"{key}.slope"),
        cos=_terms(t.get("cos", []), f"{key}.cos"),
        sin=_terms(t.get("sin", []), f"{key}.sin"),
    )


def _harmonic_dict(h: Harmonic) -> dict:
    d: dict[str, Any] = {"bias": h.bias}
    if h.slope:
        d["slope"] = h.slope
    if h.terms:
        d["cos"] = [list(t) for t in h.terms]
    return d


def _vehicle_dict(v: VehicleParams) -> dict:
    return v.to_dict()


def _vehicle(value: Any, key: str, base: VehicleParams) -> VehicleParams:
    names = VehicleParams.field_names()
    t = _table(value, key, names)
    kw: dict[str, Any] = {}
    for name, v in t.items():
        if name == "linear_damping":
            kw[name] = tuple(_vector(v, 5, f"{key}.{name}"))
        else:
            kw[name] = _number(v, f"{key}.{name}")
    try:
        return replace(base, **kw)
    except ValueError as exc:
        raise ScenarioError(f"scenario key '{key}': {exc}") from exc


def _actuator(value: Any, key: str, base: ActuatorParams) -> ActuatorParams:
    t = _table(value, key, ("u_max", "model", "horizon"))
    kw: dict[str, Any] = {}
    if "u_max" in t:
        kw["u_max"] = tuple(_vector(t["u_max"], 3, f"{key}.u_max"))
        if "horizon" not in t:
            kw["horizon"] = None
    if "horizon" in t:
        kw["horizon"] = tuple(_vector(t["horizon"], 3, f"{key}.horizon"))
    if "model" in t:
        if not isinstance(t["model"], str) or t["model"] not in ACTUATOR_MODELS:
            raise ScenarioError(
                f"scenario key '{key}.model': must be one of {sorted(ACTUATOR_MODELS)}, "
                f"got {t['model']!r}"
            )
        kw["model"] = t["model"]
    try:
        return replace(base, **kw)
    except ValueError as exc:
        raise ScenarioError(f"scenario key '{key}': {exc}") from exc


def _delay(value: Any, key: str) -> DelayModel:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        tau = _number(value, key)
        if tau < 0:
            raise ScenarioError(f"scenario key '{key}': a delay must be >= 0 [s], got {value!r}")
        return DelayModel.constant(tau)
    t = _table(
        value,
        key,
        (
            "model",
            "value",
            "bias",
            "cos",
            "sin",
            "sound_speed",
            "processing",
            "jitter",
            "max_delay",
        ),
    )
    model = t.get("model", "harmonic" if ("cos" in t or "sin" in t) else "constant")
    if not isinstance(model, str) or model not in DELAY_MODELS:
        raise ScenarioError(
            f"scenario key '{key}.model': must be one of {sorted(DELAY_MODELS)}, got {model!r}"
        )
    kw: dict[str, Any] = {"model": model}
    if "max_delay" in t:
        kw["max_delay"] = _number(t["max_delay"], f"{key}.max_delay", 0.0)
    if model == "acoustic":
        extra = sorted(set(t) & {"value", "bias", "cos", "sin"})
        if extra:
            raise ScenarioError(f"scenario key '{key}': an acoustic delay takes no {extra}")
        kw["sound_speed"] = _number(t.get("sound_speed", 1500.0), f"{key}.sound_speed", 0.0, True)
        kw["processing"] = _number(t.get("processing", 0.0), f"{key}.processing", 0.0)
        kw["jitter"] = _number(t.get("jitter", 0.0), f"{key}.jitter", 0.0)
    else:
        extra = sorted(set(t) & {"sound_speed", "processing", "jitter"})
        if extra:
            raise ScenarioError(f"scenario key '{key}': a {model} delay takes no {extra}")
        if model == "constant":
            if "cos" in t or "sin" in t:
                raise ScenarioError(
                    f"scenario key '{key}': a constant delay takes no cos/sin terms"
                )
            tau = _number(t.get("value", t.get("bias", 0.0)), f"{key}.value")
            if tau < 0:
                raise ScenarioError(
                    f"scenario key '{key}.value': a delay must be >= 0 [s], got {tau!r}"
                )
            kw["signal"] = Harmonic.constant(tau)
        else:
            kw["signal"] = _harmonic({k: t[k] for k in ("bias", "cos", "sin") if k in t}, key)
    try:
        return DelayModel(**kw)
    except ValueError as exc:
        raise ScenarioError(f"scenario key '{key}': {exc}") from exc


def _loss(value: Any, key: str) -> LossModel:
    t = _table(value, key, ("model", "p", "p_good_bad", "p_bad_good", "loss_good", "loss_bad"))
    model = t.get("model", "bernoulli" if "p" in t else "none")
    if not isinstance(model, str) or model not in LOSS_MODELS:
        raise ScenarioError(
            f"scenario key '{key}.model': must be one of {sorted(LOSS_MODELS)}, got {model!r}"
        )
    kw = {k: _number(v, f"{key}.{k}") for k, v in t.items() if k != "model"}
    try:
        return LossModel(model=model, **kw)
    except ValueError as exc:
        raise ScenarioError(f"scenario key '{key}': {exc}") from exc


def _offset(value: Any, key: str) -> Trajectory:
    if isinstance(value, (list, tuple)):
        return Trajectory.constant(_vector(value, 3, key))
    t = _table(value, key, AXES)
    return Trajectory(axes=tuple(_harmonic(t.get(ax, 0.0), f"{key}.{ax}") for ax in AXES))  # type: ignore[arg-type]


TOP_KEYS = (
    "name",
    "dt",
    "horizon",
    "seed",
    "vehicle",
    "actuator",
    "auv",
    "leader",
    "links",
    "formation",
    "disturbance",
    "faults",
)


def from_dict(data: Mapping[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from the dict of a TOML file (format: docs/scenarios.md)."""
    try:
        sc = _from_dict(data)
    except OverflowError as exc:
        raise ScenarioError(f"scenario: a number is too large ({exc})") from None
    except RecursionError:
        raise ScenarioError("scenario: arrays or tables are nested too deeply") from None
    warn_unreachable(sc)
    return sc


def _from_dict(data: Mapping[str, Any]) -> Scenario:
    t = _table(data, "<top level>", TOP_KEYS)
    for required in ("auv", "links"):
        if required not in t:
            raise ScenarioError(f"scenario key '{required}': missing (required)")
    name = t.get("name", "scenario")
    if not isinstance(name, str):
        raise ScenarioError(f"scenario key 'name': must be a string, got {name!r}")
    base_v = _vehicle(t.get("vehicle", {}), "vehicle", VehicleParams.paper())
    base_a = _actuator(t.get("actuator", {}), "actuator", ActuatorParams.paper())
    auvs = t["auv"]
    if not isinstance(auvs, list) or not auvs:
        raise ScenarioError("scenario key 'auv': must be a non-empty array of tables [[auv]]")
    eta0, nu0, vehicles, actuators = [], [], [], []
    for k, entry in enumerate(auvs):
        key = f"auv[{k}]"
        e = _table(entry, key, ("eta0", "nu0", "vehicle", "actuator"))
        if "eta0" not in e:
            raise ScenarioError(f"scenario key '{key}.eta0': missing (required)")
        eta0.append(_vector(e["eta0"], 5, f"{key}.eta0"))
        if abs(eta0[-1][3]) >= math.pi / 2 - 1e-6:
            raise ScenarioError(
                f"scenario key '{key}.eta0': pitch eta0[3] must be inside (-pi/2, pi/2) [rad], "
                f"got {eta0[-1][3]!r}"
            )
        nu0.append(_vector(e.get("nu0", [0.0] * 5), 5, f"{key}.nu0"))
        _check_initial_state(np.array([eta0[-1]]), np.array([nu0[-1]]), key)
        vehicles.append(_vehicle(e.get("vehicle", {}), f"{key}.vehicle", base_v))
        actuators.append(_actuator(e.get("actuator", {}), f"{key}.actuator", base_a))
    n = len(auvs)
    leader_t = _table(t.get("leader", {}), "leader", AXES)
    leader = Trajectory(axes=tuple(_harmonic(leader_t.get(ax, 0.0), f"leader.{ax}") for ax in AXES))  # type: ignore[arg-type]

    links_raw = t["links"]
    if not isinstance(links_raw, list) or not links_raw:
        raise ScenarioError("scenario key 'links': must be a non-empty array of tables [[links]]")
    edges, offsets_raw, links = [], [], []
    for k, entry in enumerate(links_raw):
        key = f"links[{k}]"
        e = _table(entry, key, ("to", "from", "offset", "delay", "period", "loss"))
        for req in ("to", "from"):
            if req not in e:
                raise ScenarioError(f"scenario key '{key}.{req}': missing (required)")
            if isinstance(e[req], bool) or not isinstance(e[req], int):
                raise ScenarioError(f"scenario key '{key}.{req}': must be an integer node index")
        i, j = e["to"], e["from"]
        edges.append((i, j))
        offsets_raw.append(e.get("offset"))
        if j == 0:
            extra = sorted(set(e) & {"delay", "period", "loss"})
            if extra:
                raise ScenarioError(
                    f"scenario key '{key}': the leader's link is exact "
                    "(its trajectory is on board); "
                    f"it takes no {extra}"
                )
            links.append(None)
        else:
            period = e.get("period")
            if period is not None:
                period = _number(period, f"{key}.period", 0.0, strict=True)
            links.append(
                LinkConfig(
                    delay=_delay(e.get("delay", 0.0), f"{key}.delay"),
                    period=period,
                    loss=_loss(e.get("loss", {}), f"{key}.loss"),
                )
            )
    try:
        graph = Graph(n, tuple(edges))
    except ValueError as exc:
        raise ScenarioError(f"scenario key 'links': {exc}") from exc

    shape_default = None
    if "formation" in t:
        f = _table(t["formation"], "formation", ("shape", "spacing"))
        shape = f.get("shape")
        if shape not in SHAPES:
            raise ScenarioError(
                f"scenario key 'formation.shape': must be one of {list(SHAPES)}, got {shape!r}"
            )
        spacing = _number(f.get("spacing", 8.0), "formation.spacing", 0.0, strict=True)
        shape_default = shape_offsets(graph, shape_positions(shape, n, spacing))
    offsets = []
    for k, raw in enumerate(offsets_raw):
        if raw is None:
            if shape_default is None:
                raise ScenarioError(
                    f"scenario key 'links[{k}].offset': missing; give it or a [formation] shape"
                )
            offsets.append(shape_default[k])
        else:
            offsets.append(_offset(raw, f"links[{k}].offset"))

    dist_t = _table(
        t.get("disturbance", {}), "disturbance", (*CHANNELS, "scale", "gm_sigma", "gm_tau")
    )
    try:
        disturbance = Disturbance(
            channels=tuple(_harmonic(dist_t.get(ch, 0.0), f"disturbance.{ch}") for ch in CHANNELS),
            scale=_number(dist_t.get("scale", 1.0), "disturbance.scale", 0.0),
            gm_sigma=tuple(_vector(dist_t.get("gm_sigma", [0.0] * 5), 5, "disturbance.gm_sigma")),  # type: ignore[arg-type]
            gm_tau=_number(dist_t.get("gm_tau", 30.0), "disturbance.gm_tau", 0.0, strict=True),
        )
    except ValueError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(f"scenario key 'disturbance': {exc}") from exc
    seed = t.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < MAX_SEED:
        raise ScenarioError(f"scenario key 'seed': must be an integer in [0, 2**62), got {seed!r}")
    faults = _faults(t.get("faults", []))
    return Scenario(
        name=name,
        graph=graph,
        eta0=tuple(map(tuple, eta0)),
        nu0=tuple(map(tuple, nu0)),
        vehicles=tuple(vehicles),
        actuators=tuple(actuators),
        leader=leader,
        offsets=tuple(offsets),
        links=tuple(links),
        disturbance=disturbance,
        horizon=_number(t.get("horizon", 300.0), "horizon", 0.0, strict=True),
        dt=_number(t.get("dt", 0.01), "dt", 0.0, strict=True),
        seed=seed,
        faults=faults,
    )


def _faults(value: Any) -> tuple:
    from .faults import Fault

    if not isinstance(value, list):
        raise ScenarioError("scenario key 'faults': must be an array of tables [[faults]]")
    out = []
    for k, entry in enumerate(value):
        key = f"faults[{k}]"
        e = _table(entry, key, ("kind", "start", "duration", "link", "auv", "channel", "value"))
        for req in ("kind", "start", "duration"):
            if req not in e:
                raise ScenarioError(f"scenario key '{key}.{req}': missing (required)")
        link = e.get("link")
        if link is not None and (
            not isinstance(link, list)
            or len(link) != 2
            or not all(isinstance(v, int) for v in link)
        ):
            raise ScenarioError(
                f"scenario key '{key}.link': must be [receiver, sender] AUV numbers"
            )
        try:
            out.append(
                Fault(
                    kind=e["kind"],
                    start=_number(e["start"], f"{key}.start", 0.0),
                    duration=_number(e["duration"], f"{key}.duration", 0.0, strict=True),
                    link=tuple(link) if link is not None else None,
                    auv=e.get("auv"),
                    channel=e.get("channel"),
                    value=_number(e.get("value", 0.0), f"{key}.value"),
                )
            )
        except ValueError as exc:
            if isinstance(exc, ScenarioError):
                raise
            raise ScenarioError(f"scenario key '{key}': {exc}") from exc
    return tuple(out)


def loads(text: str) -> Scenario:
    """Parse TOML text into a :class:`Scenario`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file is not valid TOML: {exc}") from exc
    except RecursionError:
        raise ScenarioError(
            "scenario file nests arrays or tables too deeply for the TOML parser"
        ) from None
    return from_dict(data)


def _read_regular(path: Path, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of ``path`` if it is a regular file (after symlinks) of at most ``limit``
    bytes: a device (``/dev/zero``) or a FIFO is refused without blocking."""
    import os
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError as exc:
        raise ScenarioError(
            f"scenario file {str(path)!r} not found (built-in names: {sorted(BUILTIN)})"
        ) from exc
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {exc.strerror}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a directory"
                if stat.S_ISDIR(st.st_mode)
                else "a FIFO"
                if stat.S_ISFIFO(st.st_mode)
                else "a device"
                if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "not a regular file"
            )
            raise ScenarioError(
                f"scenario file {str(path)!r} is {kind}; a scenario is read from a regular file"
            )
        if st.st_size > limit:
            raise ScenarioError(
                f"scenario file {str(path)!r} is {st.st_size} bytes; at most {limit} are read"
            )
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        data = b"".join(chunks)
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {exc.strerror}") from exc
    finally:
        os.close(fd)
    if len(data) > limit:
        raise ScenarioError(f"scenario file {str(path)!r} grew beyond {limit} bytes while read")
    return data


def load(path: str | Path) -> Scenario:
    """Load a scenario file (TOML), or a built-in scenario by name (see :data:`BUILTIN`).

    A ``str`` that is a built-in name (``"paper"``) is the built-in, even if a file of that
    name exists in the working directory (``"./paper"`` or a ``Path`` loads the file); the
    command line resolves ``--scenario`` the same way. A file is read only if it is a regular
    file of at most :data:`MAX_FILE_BYTES`.
    """
    if isinstance(path, str) and path in BUILTIN:
        return builtin(path)
    p = Path(path)
    if str(p) in BUILTIN and not p.exists():  # a Path("paper") that is no file: the built-in
        return builtin(str(p))
    raw = _read_regular(p)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"scenario file {str(path)!r} is not UTF-8 text (TOML files are UTF-8): {exc.reason} "
            f"at byte {exc.start}"
        ) from exc
    return loads(text)


FAULT_SCENARIOS = (
    "fault_link_outage",
    "fault_burst_loss",
    "fault_delay_spike",
    "fault_actuator_stuck",
    "fault_actuator_gain",
    "fault_actuator_limit",
    "fault_auv_lost",
)
BUILTIN = ("paper", *FAULT_SCENARIOS)


def builtin_text(name: str) -> str:
    """The TOML text of a built-in scenario, by name."""
    if name not in BUILTIN:
        raise ScenarioError(f"unknown built-in scenario {name!r}; available: {list(BUILTIN)}")
    return resources.files("auv_formation_env").joinpath("scenarios", f"{name}.toml").read_text()


def builtin(name: str) -> Scenario:
    """A scenario file shipped inside the package, by name."""
    return loads(builtin_text(name))


def paper() -> Scenario:
    """The paper's Section 5 scenario, built in code (the shipped ``paper.toml`` equals it)."""
    graph = paper_graph()
    w600 = math.pi / 600.0
    tau_a = DelayModel.harmonic(Harmonic.from_parts(bias=2.0, cos=[(-0.25, w600, 0.0)]))
    tau_b = DelayModel.harmonic(Harmonic.from_parts(bias=1.5, cos=[(0.25, w600, 0.0)]))
    links = (None, LinkConfig(tau_a), LinkConfig(tau_a), LinkConfig(tau_b), LinkConfig(tau_b))
    eta0 = (
        (-1.35, 1.0, -1.0, 0.0, 0.0),
        (-8.75, -7.0, -2.0, 0.0, 0.0),
        (6.75, -7.0, -3.0, 0.0, 0.0),
        (-2.35, -15.5, -2.0, 0.0, 0.0),
    )
    return Scenario(
        name="paper",
        graph=graph,
        eta0=eta0,
        nu0=((0.0,) * 5,) * 4,
        vehicles=(VehicleParams.paper(),) * 4,
        actuators=(ActuatorParams.paper(),) * 4,
        leader=paper_leader(),
        offsets=paper_offsets(),
        links=links,
        disturbance=Disturbance.paper(),
        horizon=300.0,
        dt=0.01,
        seed=0,
    )


GRAPHS = ("layered", "tree", "chain")


def generate(
    n_auv: int,
    shape: str = "wedge",
    spacing: float = 8.0,
    graph: str = "tree",
    delay: float = 2.0,
    delay_amplitude: float = 0.25,
    loss: LossModel | None = None,
    period: float | None = None,
    disturbance: Disturbance | None = None,
    initial_spread: float = 1.0,
    horizon: float = 300.0,
    dt: float = 0.01,
    seed: int = 0,
    name: str | None = None,
) -> Scenario:
    """A scenario of ``n_auv`` AUVs on a preset shape behind the paper's leader.

    Args:
        n_auv: number of AUVs ``N`` >= 1.
        shape: a formation shape of :data:`~auv_formation_env.formation.SHAPES`.
        spacing: distance between slots [m].
        graph: ``"tree"`` (binary, depth ``log2 N``), ``"layered"`` (the paper's pattern
            generalised) or ``"chain"``.
        delay: mean delay of every AUV-to-AUV link [s].
        delay_amplitude: amplitude of its ``cos(pi t / 600)`` variation [s] (the paper's 0.25).
        loss: packet loss of every link (default none).
        period: message period [s] (default every step).
        disturbance: the currents (default the paper's).
        initial_spread: initial virtual points are uniform within +-spread [m] per axis of their
            slots (seeded by ``seed``), at rest, level, heading north.
        horizon, dt, seed, name: as in :class:`Scenario`.
    """
    if isinstance(n_auv, bool) or not isinstance(n_auv, (int, np.integer)) or n_auv < 1:
        raise ScenarioError(f"generate: n_auv must be an integer >= 1, got {n_auv!r}")
    builders = {"layered": Graph.layered, "tree": Graph.tree, "chain": Graph.chain}
    if graph not in builders:
        raise ScenarioError(f"generate: graph must be one of {list(GRAPHS)}, got {graph!r}")
    if not (math.isfinite(initial_spread) and initial_spread >= 0.0):
        raise ScenarioError(f"generate: initial_spread must be >= 0 [m], got {initial_spread!r}")
    g = builders[graph](int(n_auv))
    try:
        pos = shape_positions(shape, int(n_auv), spacing)
    except ValueError as exc:
        raise ScenarioError(f"generate: {exc}") from exc
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2024]))
    vehicles = (VehicleParams.paper(),) * int(n_auv)
    ell = vehicles[0].ell
    y0 = pos + rng.uniform(-initial_spread, initial_spread, size=pos.shape)
    eta0 = tuple((y[0] - ell, y[1], y[2], 0.0, 0.0) for y in y0)
    w600 = math.pi / 600.0
    tau = DelayModel.harmonic(Harmonic.from_parts(bias=delay, cos=[(delay_amplitude, w600, 0.0)]))
    link = LinkConfig(tau, period=period, loss=LossModel() if loss is None else loss)
    return Scenario(
        name=name or f"generated-{shape}-{graph}-n{n_auv}",
        graph=g,
        eta0=eta0,
        nu0=((0.0,) * 5,) * int(n_auv),
        vehicles=vehicles,
        actuators=(ActuatorParams.paper(),) * int(n_auv),
        leader=paper_leader(),
        offsets=shape_offsets(g, pos),
        links=tuple(None if j == 0 else link for _, j in g.edges),
        disturbance=Disturbance.paper() if disturbance is None else disturbance,
        horizon=horizon,
        dt=dt,
        seed=seed,
    )
