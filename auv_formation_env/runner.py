"""One-call closed-loop runs: scenario + controller + estimator -> time series and metrics.

The readers of a finished :class:`~auv_formation_env.core.Simulation` live here too:
:func:`summarize` (the metrics dict: keys and units in :mod:`auv_formation_env.metrics`),
:func:`held_metrics`, :func:`held_exit_steps` and :func:`link_names`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controller_api import ControllerDriver, missing_methods
from .controllers import FS_ZERO, LO, UP, ControllerConfig, funnel
from .core import Simulation
from .estimators import EstimatorConfig
from .layout import (
    A_EXIT,
    A_IAE,
    A_LASTV,
    A_MAXT,
    A_OUT,
    A_OUTSS,
    A_REC,
    A_SAT,
    A_SSMAX,
    A_TV,
    FA_MAXSUM,
    LK_AGEMAX,
    LK_AGESUM,
    LK_DELIV,
    LK_LOST,
    LK_OVER,
    LK_SENT,
    LK_SETP,
    LK_SETV,
)
from .metrics import AXES, CHANNELS, SUCCESS_INSIDE, MetricsConfig
from .scenario import Scenario
from .state import Records

__all__ = [
    "RunResult",
    "run",
    "summarize",
    "held_metrics",
    "held_exit_steps",
    "link_names",
    "MemoryBudgetError",
    "available_memory",
    "record_bytes",
    "check_record_memory",
]

#: Records may take at most this fraction of the memory available when a run starts.
MEMORY_FRACTION = 0.5


class MemoryBudgetError(ValueError):
    """A run whose records would not fit in memory (the message has the numbers and the record
    stride that would fit)."""


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``; else the free
    physical pages; None if unknown)."""
    import os

    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def record_bytes(n_records: int, b: int, n: int, n_links: int) -> int:
    """Bytes of :class:`~auv_formation_env.state.Records` of ``n_records`` records of ``b``
    formations of ``n`` AUVs with ``n_links`` AUV-to-AUV links (every field, float64)."""
    from dataclasses import fields as dc_fields

    one = Records.empty(b, 1, n, n_links)
    per = sum(getattr(one, f.name).nbytes for f in dc_fields(one))
    return int(per) * int(n_records)


def check_record_memory(
    n_steps: int,
    record_every: int,
    n: int,
    n_links: int,
    b: int = 1,
    available: int | None = None,
) -> int:
    """Refuse a run whose records would take more than :data:`MEMORY_FRACTION` of the available
    memory, naming the numbers and the smallest record stride that fits.

    Args:
        n_steps: steps of the run.
        record_every: record stride [steps].
        n, n_links, b: AUVs, AUV-to-AUV links and formations.
        available: bytes available (default :func:`available_memory`; unknown: no check).

    Returns:
        The bytes the records need.

    Raises:
        MemoryBudgetError: they would not fit.
    """
    n_rec = n_steps // record_every + 1
    need = record_bytes(n_rec, b, n, n_links)
    avail = available_memory() if available is None else available
    if avail is None or need <= MEMORY_FRACTION * avail:
        return need
    per = record_bytes(1, b, n, n_links)
    fit = max(2, int(MEMORY_FRACTION * avail // per))  # records that fit
    stride = max(record_every + 1, -(-n_steps // (fit - 1)))
    while record_bytes(n_steps // stride + 1, b, n, n_links) > MEMORY_FRACTION * avail:
        stride += 1
    gib = 2.0**30
    offer = record_bytes(n_steps // stride + 1, b, n, n_links)
    raise MemoryBudgetError(
        f"the records of this run would need {need / gib:,.1f} GiB ({n_rec} records every "
        f"{record_every} step(s) of {n_steps} steps, {per} bytes each for {b} formation(s) of "
        f"{n} AUVs and {n_links} links) but {avail / gib:,.1f} GiB of memory is available "
        f"(records may use {MEMORY_FRACTION:.0%} of it); record every {stride} steps instead "
        f"(--record-every {stride}: {offer / gib:,.2f} GiB), or shorten the horizon"
    )


@dataclass
class RunResult:
    """The outcome of :func:`run` (formation 0 of the batch).

    Attributes:
        records: the recorded time series (:class:`~auv_formation_env.state.Records`).
        metrics: the metrics dict of :func:`summarize`.
        params: every setting the run used (scenario, controller, estimator, metrics, seed).
        links: ``"i<-j"`` names of the links, the order of ``records.pred_error``.
        wall_time: seconds spent stepping (compile excluded when warm).
        diverged_at: time [s] of the last finite step when the run diverged (a non-finite
            state or a pitch at +-90 deg: it stopped there, ``records`` and ``metrics`` cover
            it up to there and ``metrics["diverged"]`` is True), or the end time when the states
            stayed finite but a metric did not (``metrics["nonfinite_metrics"]`` names them);
            None if it did not.
    """

    records: Records
    metrics: dict[str, Any]
    params: dict[str, Any]
    links: list[str] = field(default_factory=list)
    wall_time: float = 0.0
    diverged_at: float | None = None

    @property
    def diverged(self) -> bool:
        """The run diverged (see :attr:`diverged_at`)."""
        return self.diverged_at is not None


def run(
    scenario: Scenario,
    controller: ControllerConfig | Any | None = None,
    estimator: EstimatorConfig | None = None,
    horizon: float | None = None,
    record_every: int = 1,
    seed: int | None = None,
    metrics: MetricsConfig | None = None,
    progress: bool = False,
    oracle: bool = False,
) -> RunResult:
    """Run one scenario in closed loop and return its records and metrics.

    Args:
        scenario: the scenario (its horizon unless ``horizon`` is given) [s].
        controller: a built-in controller's settings (default: PPC with Table 4's values), or
            a Python controller (:mod:`~auv_formation_env.controller_api`: ``reset(view,
            seed)``, ``act(view) -> forces (B, N, 3)``, optional ``period``), which then
            drives the simulation from the on-board views; its forces go through the same
            actuators and are scored by the same metrics, on Table 4's funnel.
        estimator: neighbour-state estimator (default: RSIOP); for a Python controller, the
            one whose estimates its view shows.
        horizon: override of the scenario's horizon [s], > 0.
        record_every: record stride in steps (1 records every ``dt``).
        seed: seed of the random parts (default: the scenario's).
        metrics: thresholds of the metrics.
        progress: show a progress bar.
        oracle: give a Python controller the oracle fields of the view (true neighbour
            states); the result's ``params["controller"]["oracle"]`` says so.

    Raises:
        MemoryBudgetError: the records would not fit in memory (before anything runs).
        ~auv_formation_env.controller_api.ControllerError: a Python controller raised or
            returned bad forces (the message names it, the step and the formation).
    """
    python = controller is not None and not isinstance(controller, ControllerConfig)
    if python and missing_methods(controller):
        raise TypeError(
            "controller must be a ControllerConfig or a Python controller with reset(view, "
            f"seed) and act(view), got {type(controller).__name__}"
        )
    if oracle and not python:
        raise ValueError("oracle=True is an option of Python controllers (the view's fields)")
    if horizon is not None:
        scenario = scenario.replace(horizon=float(horizon))
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
    n_links = sum(1 for _, j in scenario.graph.edges if j != 0)
    check_record_memory(scenario.n_steps, record_every, scenario.n_auv, n_links)
    user = controller if python else None
    if python:
        controller = ControllerConfig(kind="none")  # Table 4's funnel for the metrics
    elif controller is None:
        controller = ControllerConfig()
    estimator = EstimatorConfig() if estimator is None else estimator
    metrics = MetricsConfig() if metrics is None else metrics
    sim = Simulation(
        scenario,
        controller=controller,
        estimator=estimator,
        seeds=None if seed is None else [int(seed)],
        metrics=metrics,
        mode="direct" if python else "reference",
    )
    driver = None
    if user is not None:
        driver = ControllerDriver(user, sim, oracle=oracle)
        driver.reset()
    t0 = time.perf_counter()
    records, diverged_at = _run_to_divergence(sim, record_every, progress, driver=driver)
    wall = time.perf_counter() - t0
    params = {
        "scenario": scenario.name,
        "dt": scenario.dt,
        "horizon": scenario.horizon,
        "seed": int(sim.seeds[0]),
        "controller": controller.to_dict() if driver is None else driver.describe(),
        "estimator": estimator.to_dict(),
        "metrics": {
            "settle_band": metrics.settle_band,
            "steady_from": float(sim.params_view("mpar")["steady_from"]),
            "pred_band_pos": metrics.pred_band_pos,
            "pred_band_vel": metrics.pred_band_vel,
        },
        "record_every": record_every,
    }
    m = summarize(sim)
    if diverged_at is None and m.get("nonfinite_metrics"):
        diverged_at = float(sim.step_index[0] * sim.dt)  # finite states, non-finite metrics: marked
    m["diverged"] = diverged_at is not None
    m["diverged_at"] = diverged_at
    return RunResult(records, m, params, link_names(sim), wall, diverged_at)


def _run_to_divergence(
    sim: Simulation, record_every: int, progress: bool, chunk: int = 1000, driver=None
) -> tuple[Records, float | None]:
    """:meth:`Simulation.run` of formation 0 to the horizon, except that a divergence ends the
    run (instead of raising) with the records cut after the last finite step; returns the
    records and that step's time [s] (None if it did not diverge). With a ``driver``
    (:class:`~auv_formation_env.controller_api.ControllerDriver`) the steps go one control
    period at a time, with its controller's forces."""
    from dataclasses import fields as dc_fields

    total = sim.max_steps
    rec = Records.empty(sim.n_b, total // record_every + 1, sim.n_auv, sim.n_links)
    sim._record_current(rec, record_every)  # phase A of step 0, as Simulation.run does
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total - sim.k, unit="step", desc="simulate", leave=False)
    try:
        while sim.k < total:
            if driver is not None:
                m = min(driver.n_sub, total - sim.k)
                driver.step(records=rec, record_every=record_every, n_steps=m)
            else:
                m = min(chunk, total - sim.k)
                sim.advance(m, records=rec, record_every=record_every)
            if bar is not None:
                bar.update(m)
            if sim.status[0] >= 0:
                break
    finally:
        if bar is not None:
            bar.close()
    if sim.status[0] < 0:
        return rec, None
    last = int(sim.status[0])  # the last step whose state was finite (recorded at phase A)
    keep = last // record_every + 1
    cut = {f.name: getattr(rec, f.name) for f in dc_fields(rec)}
    cut = {k: (v[:keep] if k == "t" else v[:, :keep]) for k, v in cut.items()}
    return Records(**cut), last * sim.dt


# --------------------------------------------------------------------------------------------
# Readers of a Simulation
# --------------------------------------------------------------------------------------------


def held_exit_steps(sim: Simulation, b: int, err: np.ndarray, horizon: float) -> int:
    """AUV-steps (of ``sim.dt``) from formation ``b``'s freeze to ``horizon`` [s] in which the
    true errors ``err (N, 3)`` [m], held, are outside each AUV's funnel (21) as the kernel counts
    them (``e >= upper`` or ``e <= -lower``), with the funnel's own clock (from ``t = 0``, or from
    the AUV's first post-start messages under ``funnel_start="first_message"``; an AUV whose
    funnel had not started by the freeze keeps its initial width)."""
    dt = sim.dt
    k0, k1 = int(sim.step_index[b]), int(round(horizon / dt))
    if k1 <= k0:
        return 0
    t = np.arange(k0, k1) * dt  # (K,)
    ctl = sim.params_view("ctl")
    fresh = sim.fresh[b]  # (N,) the funnel's start per AUV, < 0 if not started
    if ctl["funnel_start"] == FS_ZERO:
        tf = np.broadcast_to(t[:, None], (t.size, fresh.size))
    else:
        tf = np.where(fresh[None, :] >= 0.0, t[:, None] - fresh[None, :], 0.0)
    # (K, N, 3, 2) half-widths from the metrics funnel's initial widths g0_scored (N, 3, 2)
    g_inf, decay = float(ctl["g_inf"]), float(ctl["decay"])
    width, _ = funnel(tf[:, :, None, None], sim.g0_scored[b][None], g_inf, decay)
    e = err[None]
    return int(np.count_nonzero((e >= width[..., UP]) | (e <= -width[..., LO])))


def held_metrics(
    sim: Simulation, b: int, m: dict[str, Any], last_err: np.ndarray, horizon: float
) -> dict[str, Any]:
    """The held metrics of formation ``b`` to ``horizon`` [s], from its :func:`summarize` dict
    ``m`` and the last finite true errors ``last_err (N, 3)`` [m] before it froze:
    ``iae_held`` (per axis, the IAE with that error held from the divergence to the horizon;
    ``iae`` when nothing diverged) and ``funnel_exit_steps_held`` (the funnel exit steps plus
    the remaining AUV-steps in which the held error is outside the still-shrinking funnel,
    :func:`held_exit_steps`). Diverging episodes so rank below bad but finished ones."""
    iae = dict(m["iae"])
    exits = m["funnel_exit_steps_total"]
    if m["diverged"]:
        rest = max(0.0, horizon - m["duration"])
        for c, ax in enumerate(AXES):
            iae[ax] += rest * float(np.abs(last_err[:, c]).sum())
        exits += held_exit_steps(sim, b, last_err, horizon)
    return {"iae_held": iae, "funnel_exit_steps_held": exits}


def link_names(sim: Simulation) -> list[str]:
    """``"i<-j"`` names of the AUV-to-AUV links, in the core's link order."""
    return [f"{i + 1}<-{j + 1}" for i, j in zip(sim.link_recv, sim.link_send, strict=True)]


def _settle(last: float, t_end: float, dt: float) -> float | None:
    if last >= t_end - 1.5 * dt:
        return None
    return round(max(0.0, last + dt), 10)


def _axes(values) -> dict[str, float]:
    return {ax: float(v) for ax, v in zip(AXES, values, strict=True)}


def _channels(values) -> dict[str, float]:
    return {ch: float(v) for ch, v in zip(CHANNELS, values, strict=True)}


def summarize(sim: Simulation, b: int = 0) -> dict[str, Any]:
    """The metrics of formation ``b`` of ``sim`` since its last reset (see the module docstring).

    Args:
        sim: a simulation that has been advanced at least one step.
        b: index of the formation in the batch.

    Returns:
        A JSON-serialisable dict with the keys of the module docstring, plus ``duration`` [s]
        and ``steps``.
    """
    if not 0 <= b < sim.n_b:
        raise IndexError(f"formation index {b} outside the batch of {sim.n_b}")
    steps = int(sim.step_index[b])  # this formation's own steps (a diverged one stopped early)
    if steps < 1:
        raise ValueError("summarize needs a simulation advanced by at least one step")
    dt = sim.dt
    t_end = steps * dt
    acc, lacc = sim.acc[b], sim.lacc[b]
    n_samples = steps * sim.n_auv
    last = acc[:, A_LASTV : A_LASTV + 3].max(axis=0)
    out: dict[str, Any] = {
        "duration": t_end,
        "steps": steps,
        "iae": _axes(acc[:, A_IAE : A_IAE + 3].sum(axis=0)),
        "max_sum_abs_error": _axes(sim.facc[b, FA_MAXSUM : FA_MAXSUM + 3]),
        "settling_time": {ax: _settle(v, t_end, dt) for ax, v in zip(AXES, last, strict=True)},
        "steady_state_max_abs_error": _axes(acc[:, A_SSMAX : A_SSMAX + 3].max(axis=0)),
        "steady_state_from": float(sim.params_view("mpar")["steady_from"]),
        "funnel_exit_steps": {
            ax: int(v) for ax, v in zip(AXES, acc[:, A_EXIT : A_EXIT + 3].sum(axis=0), strict=True)
        },
        "max_abs_input": _channels(acc[:, A_MAXT : A_MAXT + 3].max(axis=0)),
        "saturated_fraction": _channels(acc[:, A_SAT : A_SAT + 3].sum(axis=0) / n_samples),
        "input_total_variation": _channels(acc[:, A_TV : A_TV + 3].sum(axis=0)),
    }
    out["funnel_exit_steps_total"] = int(sum(out["funnel_exit_steps"].values()))
    # steps k < steps with k dt >= steady_from (as the kernel counts them)
    k_ss = max(0, steps - math.ceil((float(sim.params_view("mpar")["steady_from"]) - 1e-9) / dt))
    out["inside_funnel_fraction"] = float(1.0 - acc[:, A_OUT].sum() / n_samples)
    steady = float(1.0 - acc[:, A_OUTSS].max() / k_ss) if k_ss > 0 else 1.0
    out["inside_funnel_fraction_steady"] = steady
    out["funnel_recoveries"] = int(acc[:, A_REC].sum())
    out["diverged"] = bool(sim.status[b] >= 0)
    out["success"] = bool(not out["diverged"] and steady >= SUCCESS_INSIDE)
    pred, links = {}, {}
    # phase A runs at steps 0..k, so k + 1 age samples
    n_obs = steps + 1
    for lk, name in enumerate(link_names(sim)):
        sp, sv = _settle(lacc[lk, LK_SETP], t_end, dt), _settle(lacc[lk, LK_SETV], t_end, dt)
        pred[name] = {
            "position": sp,
            "velocity": sv,
            "both": None if sp is None or sv is None else max(sp, sv),
        }
        links[name] = {
            "sent": int(lacc[lk, LK_SENT]),
            "lost": int(lacc[lk, LK_LOST]),
            "delivered": int(lacc[lk, LK_DELIV]),
            "overflow": int(lacc[lk, LK_OVER]),
            "mean_age": float(lacc[lk, LK_AGESUM] / n_obs),
            "max_age": float(lacc[lk, LK_AGEMAX]),
        }
    out["prediction_settling_time"] = pred
    out["links"] = links
    bad = _nonfinite(out)
    if bad:
        # finite inputs, non-finite results (a huge offset or leader slope overflowed the IAE):
        # a divergence, never nulls beside "diverged": false
        out["diverged"], out["success"] = True, False
        out["nonfinite_metrics"] = bad
    return _finite(out)


def _nonfinite(obj, key: str = "") -> list[str]:
    """The dotted keys of ``obj``'s non-finite floats."""
    if isinstance(obj, dict):
        return [k for kk, v in obj.items() for k in _nonfinite(v, f"{key}.{kk}" if key else kk)]
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        return [key]
    return []


def _finite(obj):
    """Replace non-finite floats by ``None`` so that the dict is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
