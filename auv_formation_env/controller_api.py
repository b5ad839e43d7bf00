"""Bring your own controller: the protocol a Python controller follows, and its driver.

A controller is any object with

- ``period`` [s]: how often it acts, a multiple of the scenario's ``dt`` (``dt`` itself when
  the attribute is missing); its forces are held over the period;
- ``reset(view, seed)``: called once per episode after the simulation's reset, with the
  :class:`~auv_formation_env.onboard.OnboardView` of the first instant and ``seed (B,)`` the
  formations' seeds (for a controller that draws random numbers);
- ``act(view) -> forces``: the commanded forces and moments ``(B, N, 3)`` [N, N m, N m]
  (surge force, pitch moment, yaw moment) of every AUV of every formation, from the view of
  the current instant. They go through the actuator model (saturation, faults) like the
  built-in controllers' commands and are scored by the same true-state metrics.

The plant, the acoustic links, the built-in estimator (whose estimates the view shows), the
actuators and the metrics run in the compiled kernel between calls. :func:`load_controller`
makes one from ``"package.module:Class"`` and a TOML or JSON file of constructor arguments:
importing a module runs its code, so load only code you trust.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from .checks import whole_steps
from .onboard import OnboardView

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

if TYPE_CHECKING:
    from .core import Simulation
    from .state import Records

__all__ = [
    "Controller",
    "ControllerError",
    "ControllerLoadError",
    "ControllerDriver",
    "missing_methods",
    "controller_label",
    "controller_period",
    "is_controller_spec",
    "load_controller",
]


@runtime_checkable
class Controller(Protocol):
    """What :class:`ControllerDriver` calls (module docstring); ``period`` is optional."""

    def reset(self, view: OnboardView, seed: np.ndarray) -> None:
        """Start an episode at the view's first instant; ``seed (B,)`` int64."""

    def act(self, view: OnboardView) -> np.ndarray:
        """Commanded forces ``(B, N, 3)`` [N, N m, N m] for the coming period."""


class ControllerError(RuntimeError):
    """A controller raised, or returned forces of the wrong shape or non-finite ones."""


class ControllerLoadError(ValueError):
    """A ``module:Class`` that does not import or build, or a bad arguments file."""


def missing_methods(obj: Any) -> list[str]:
    """The controller methods (``reset``, ``act``) that ``obj`` lacks (empty: it is one)."""
    return [m for m in ("reset", "act") if not callable(getattr(obj, m, None))]


def search_current_folder() -> None:
    """Put the current folder first on ``sys.path`` (as ``python -m`` does), where the command
    lines look for a ``package.module:Class`` first."""
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())


def controller_label(controller: Any) -> str:
    """The controller's name in results and messages: its ``name`` attribute if it has a
    non-empty string one, else its class name."""
    name = getattr(controller, "name", None)
    if isinstance(name, str) and name.strip():
        return name.strip()
    return type(controller).__name__


def controller_period(controller: Any, dt: float) -> tuple[int, float]:
    """``(steps, period)``: the controller's ``period`` [s] (``dt`` when it has none) as a
    whole number of steps of ``dt`` [s]; ``ValueError`` naming the controller otherwise."""
    period = getattr(controller, "period", None)
    if period is None:
        return 1, float(dt)
    name = controller_label(controller)
    if isinstance(period, bool) or not isinstance(period, (int, float)):
        raise ValueError(f"controller {name}: period must be a number [s], got {period!r}")
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"controller {name}: period must be a finite number > 0 [s], got {period}")
    n = whole_steps(period, dt)
    if n is None:
        raise ValueError(
            f"controller {name}: period {period} s must be a multiple of the scenario's dt ({dt} s)"
        )
    return n, n * dt


def is_controller_spec(text: object) -> bool:
    """Whether ``text`` has the form ``package.module:Class`` (a path to a file never has:
    it has no ``:`` followed by an identifier)."""
    if not isinstance(text, str) or text.count(":") != 1:
        return False
    mod, attr = text.split(":")
    return all(p.isidentifier() for p in mod.split(".")) and all(
        p.isidentifier() for p in attr.split(".")
    )


def _read_args(args: str | Path | dict | None) -> dict[str, Any]:
    if args is None:
        return {}
    if isinstance(args, dict):
        return dict(args)
    path = Path(args)
    if not path.is_file():
        raise ControllerLoadError(f"no controller arguments file {str(path)!r}")
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        elif path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            raise ControllerLoadError(
                f"controller arguments file {str(path)!r}: the name must end in .toml or .json"
            )
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ControllerLoadError(
            f"controller arguments file {str(path)!r} does not parse: {exc}"
        ) from exc
    if not isinstance(data, dict):
        raise ControllerLoadError(
            f"controller arguments file {str(path)!r} must hold a table (keyword arguments), "
            f"got {type(data).__name__}"
        )
    return data


def load_controller(
    spec: str, args: str | Path | dict | None = None, search_cwd: bool = False
) -> Any:
    """The controller ``Class(**args)`` named by ``spec = "package.module:Class"``.

    ``args`` is a dict, or a ``.toml`` or ``.json`` file holding one, of keyword arguments
    for the constructor. **Importing the module runs its code**: load only code you trust.
    The module is found on ``sys.path``; with ``search_cwd`` (the command lines) the current
    folder is searched first, as ``python -m`` does.

    Raises:
        ControllerLoadError: ``spec`` is not of that form, the module does not import (the
            message names the module and its error), it has no such attribute, the
            constructor fails, the object has no ``act``/``reset``, or the arguments file is
            missing, does not parse or is not a table.
    """
    if not is_controller_spec(spec):
        raise ControllerLoadError(f"a controller is named 'package.module:Class', got {spec!r}")
    mod_name, attr = spec.split(":")
    kwargs = _read_args(args)
    if search_cwd:
        search_current_folder()
    try:
        module = importlib.import_module(mod_name)
    except Exception as exc:  # noqa: BLE001 - any error of the user's module, named
        raise ControllerLoadError(
            f"controller {spec!r}: module {mod_name!r} does not import: {type(exc).__name__}: {exc}"
        ) from exc
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerLoadError(f"controller {spec!r}: {mod_name!r} has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ControllerLoadError(f"controller {spec!r}: {attr!r} is not a class or function")
    try:
        ctl = obj(**kwargs)
    except Exception as exc:  # noqa: BLE001 - the user's constructor, named
        raise ControllerLoadError(
            f"controller {spec!r}: {attr}(**{sorted(kwargs)}) failed: {type(exc).__name__}: {exc}"
        ) from exc
    missing = missing_methods(ctl)
    if missing:
        raise ControllerLoadError(
            f"controller {spec!r}: the object has no {' or '.join(missing)} method "
            "(a controller has reset(view, seed) and act(view) -> forces (B, N, 3))"
        )
    return ctl


class ControllerDriver:
    """Runs a Python controller on a ``mode="direct"`` :class:`~auv_formation_env.core.
    Simulation`: :meth:`reset` once per episode, then :meth:`step` per control period.

    Args:
        controller: the controller (module docstring).
        sim: the simulation, in ``"direct"`` mode (the forces are the command).
        oracle: give the controller the oracle fields of the view.
    """

    def __init__(self, controller: Any, sim: Simulation, oracle: bool = False) -> None:
        if sim.mode != "direct":
            raise ValueError(
                f"a Python controller drives a Simulation in mode='direct', got {sim.mode!r}"
            )
        missing = missing_methods(controller)
        if missing:
            raise TypeError(
                f"{controller_label(controller)} is not a controller: it has no "
                f"{' or '.join(missing)} method"
            )
        self.controller = controller
        self.sim = sim
        self.label = controller_label(controller)
        self.n_sub, self.period = controller_period(controller, sim.dt)
        self.view = OnboardView(sim, oracle=oracle)

    def _where(self) -> str:
        s = self.sim
        return f"step {s.k} (t = {s.t:g} s)"

    def reset(self) -> None:
        """Call the controller's ``reset`` with the view of the simulation's current (first)
        instant and the formations' seeds."""
        self.view.refresh()
        try:
            self.controller.reset(self.view, self.sim.seeds.copy())
        except Exception as exc:  # noqa: BLE001 - the user's code, named
            raise ControllerError(
                f"controller {self.label} raised in reset at {self._where()}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc

    def act(self) -> np.ndarray:
        """The controller's forces ``(B, N, 3)`` [N, N m] for the current instant, checked:
        ``ControllerError`` naming the controller, the step and the formation when it raises
        or returns the wrong shape or non-finite forces (formations that have diverged are
        frozen and not checked; their forces are unused)."""
        s = self.sim
        self.view.refresh()
        try:
            out = self.controller.act(self.view)
        except Exception as exc:  # noqa: BLE001 - the user's code, named
            raise ControllerError(
                f"controller {self.label} raised at {self._where()} (formations 0-"
                f"{s.n_b - 1}): {type(exc).__name__}: {exc}"
            ) from exc
        want = (s.n_b, s.n_auv, 3)
        try:
            forces = np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ControllerError(
                f"controller {self.label} at {self._where()}: act() must return numbers of "
                f"shape {want} [N, N m], got {type(out).__name__} ({exc})"
            ) from exc
        if forces.shape != want:
            raise ControllerError(
                f"controller {self.label} at {self._where()}: act() must return forces of "
                f"shape (B, N, 3) = {want} [N, N m], got shape {forces.shape}"
            )
        live = s.status < 0
        bad = live[:, None] & ~np.isfinite(forces).all(axis=2)
        if bad.any():
            b, i = (int(v) for v in np.argwhere(bad)[0])
            raise ControllerError(
                f"controller {self.label} at {self._where()}: non-finite force for formation "
                f"{b} (seed {int(s.seeds[b])}), AUV {i}: {forces[b, i].tolist()} "
                f"({int(bad.sum())} AUV(s) in all)"
            )
        if not live.all():
            forces = np.where(live[:, None, None], forces, 0.0)  # frozen: never applied
        return forces

    def step(
        self, records: Records | None = None, record_every: int = 1, n_steps: int | None = None
    ) -> None:
        """One control period: the controller's forces, held over ``period`` (or ``n_steps``
        steps, the last period of a horizon that is not a multiple of it) while the kernel
        advances the simulation (recording into ``records`` every ``record_every`` steps)."""
        forces = self.act()
        n = self.n_sub if n_steps is None else n_steps
        if records is None:
            self.sim.u_ext[...] = forces
            self.sim.advance_with_u_ext(n)
        else:
            self.sim.advance(n, forces, records=records, record_every=record_every)

    def describe(self) -> dict[str, Any]:
        """The run's record of the controller (``RunResult.params["controller"]``)."""
        cls = type(self.controller)
        return {
            "kind": "python",
            "label": self.label,
            "class": f"{cls.__module__}:{cls.__qualname__}",
            "period": self.period,
            "oracle": self.view.oracle,
        }
