"""One-call closed-loop runs: scenario + controller + estimator -> time series and metrics."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from .controllers import ControllerConfig
from .core import MetricsConfig, Records, Simulation
from .estimators import EstimatorConfig
from .metrics import link_names, summarize
from .scenario import Scenario

__all__ = [
    "RunResult",
    "run",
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
    """Bytes of :class:`~auv_formation_env.core.Records` of ``n_records`` records of ``b``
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
        records: the recorded time series (:class:`~auv_formation_env.core.Records`).
        metrics: the metrics dict of :func:`~auv_formation_env.metrics.summarize`.
        params: every setting the run used (scenario, controller, estimator, metrics, seed).
        links: ``"i<-j"`` names of the links, the order of ``records.pred_error``.
        wall_time: seconds spent stepping (compile excluded when warm).
        diverged_at: time [s] of the last finite step when the run diverged (a non-finite
            state or a pitch at +-90 deg: it stopped there, ``records`` and ``metrics`` cover
            it up to there and ``metrics["diverged"]`` is True); None if it did not.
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
    controller: ControllerConfig | None = None,
    estimator: EstimatorConfig | None = None,
    horizon: float | None = None,
    record_every: int = 1,
    seed: int | None = None,
    metrics: MetricsConfig | None = None,
    progress: bool = False,
) -> RunResult:
    """Run one scenario in closed loop and return its records and metrics.

    Args:
        scenario: the scenario (its horizon unless ``horizon`` is given) [s].
        controller: reference controller settings (default: PPC with Table 4's values).
        estimator: neighbour-state estimator (default: RSIOP).
        horizon: override of the scenario's horizon [s], > 0.
        record_every: record stride in steps (1 records every ``dt``).
        seed: seed of the random parts (default: the scenario's).
        metrics: thresholds of the metrics.
        progress: show a progress bar.

    Raises:
        MemoryBudgetError: the records would not fit in memory (before anything runs).
    """
    if horizon is not None:
        scenario = scenario.replace(horizon=float(horizon))
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
    n_links = sum(1 for _, j in scenario.graph.edges if j != 0)
    check_record_memory(scenario.n_steps, record_every, scenario.n_auv, n_links)
    controller = ControllerConfig() if controller is None else controller
    estimator = EstimatorConfig() if estimator is None else estimator
    metrics = MetricsConfig() if metrics is None else metrics
    sim = Simulation(
        scenario,
        controller=controller,
        estimator=estimator,
        seeds=None if seed is None else [int(seed)],
        metrics=metrics,
    )
    t0 = time.perf_counter()
    records, diverged_at = _run_to_divergence(sim, record_every, progress)
    wall = time.perf_counter() - t0
    params = {
        "scenario": scenario.name,
        "dt": scenario.dt,
        "horizon": scenario.horizon,
        "seed": int(sim.seeds[0]),
        "controller": controller.to_dict(),
        "estimator": estimator.to_dict(),
        "metrics": {
            "settle_band": metrics.settle_band,
            "steady_from": float(sim.mpar[1]),
            "pred_band_pos": metrics.pred_band_pos,
            "pred_band_vel": metrics.pred_band_vel,
        },
        "record_every": record_every,
    }
    m = summarize(sim)
    m["diverged"] = diverged_at is not None
    m["diverged_at"] = diverged_at
    return RunResult(records, m, params, link_names(sim), wall, diverged_at)


def _run_to_divergence(
    sim: Simulation, record_every: int, progress: bool, chunk: int = 1000
) -> tuple[Records, float | None]:
    """:meth:`Simulation.run` of formation 0 to the horizon, except that a divergence ends the
    run (instead of raising) with the records cut after the last finite step; returns the
    records and that step's time [s] (None if it did not diverge)."""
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
