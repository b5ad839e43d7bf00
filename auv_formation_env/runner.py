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

__all__ = ["RunResult", "run"]


@dataclass
class RunResult:
    """The outcome of :func:`run` (formation 0 of the batch).

    Attributes:
        records: the recorded time series (:class:`~auv_formation_env.core.Records`).
        metrics: the metrics dict of :func:`~auv_formation_env.metrics.summarize`.
        params: every setting the run used (scenario, controller, estimator, metrics, seed).
        links: ``"i<-j"`` names of the links, the order of ``records.pred_error``.
        wall_time: seconds spent stepping (compile excluded when warm).
    """

    records: Records
    metrics: dict[str, Any]
    params: dict[str, Any]
    links: list[str] = field(default_factory=list)
    wall_time: float = 0.0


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
    """
    if horizon is not None:
        scenario = scenario.replace(horizon=float(horizon))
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
    records = sim.run(record_every=record_every, progress=progress)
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
    return RunResult(records, summarize(sim), params, link_names(sim), wall)
