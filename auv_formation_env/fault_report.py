"""How each controller copes with each shipped fault scenario (``auv-formation faults``).

For every ``fault_*`` scenario and every run of :data:`report.RUNS` it reports the funnel exits,
the IAE, and the *recovery time* (:func:`recovery_time`): how long after the fault ends the run is
back to the performance of the same controller without the fault.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from . import atomic
from .controllers import ControllerConfig
from .estimators import EstimatorConfig
from .report import RUNS
from .runner import run
from .scenario import FAULT_SCENARIOS, Scenario, builtin

__all__ = ["recovery_time", "run_faults", "LEGACY_FILES"]

#: The files ``faults`` writes.
LEGACY_FILES = ("faults.json", "faults.md")


def recovery_time(
    t: np.ndarray,
    error: np.ndarray,
    nominal: np.ndarray,
    end: float,
    hold: float = 10.0,
) -> float | None:
    """Seconds after ``end`` until the faulted run is back to the fault-free run's performance.

    With ``S(t) = sum_i |e_i(t)|_1`` (true errors ``(T, N, 3)``) of the faulted run and ``S_n``
    of the same controller without the fault: the first ``t >= end`` from which
    ``S <= S_n + max(0.1 m, 0.2 S_n)`` holds for ``hold`` seconds; ``None`` if never.
    """
    s = np.abs(error).sum(axis=(1, 2))
    sn = np.abs(nominal).sum(axis=(1, 2))
    ok = s <= sn + np.maximum(0.1, 0.2 * sn)
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    need = max(1, int(round(hold / dt)))
    idx = np.flatnonzero(t >= end - 1e-9)
    for k in idx:
        if k + need > t.size:
            return None
        if ok[k : k + need].all():
            return float(t[k] - end)
    return None


def run_faults(
    out: str | Path,
    horizon: float | None = None,
    scenarios: tuple[str, ...] = FAULT_SCENARIOS,
    output_set: atomic.OutputSet | None = None,
) -> list[dict[str, Any]]:
    """Run every fault scenario under every reference run; write ``faults.json``/``faults.md``
    as one output set (:class:`~auv_formation_env.atomic.OutputSet`; with ``output_set`` the
    caller commits it). A run that diverges is kept, marked ``diverged`` (its metrics up to
    the divergence, no recovery time)."""
    own = output_set is None
    oset = atomic.OutputSet(out, "faults", LEGACY_FILES) if own else output_set
    try:
        rows = _run_faults(oset.staging, horizon, scenarios)
        if own:
            oset.commit(
                {"diverged": [f"{r['scenario']}/{r['run']}" for r in rows if r["diverged"]]}
            )
    finally:
        if own and not oset.committed:
            oset.abort()
    return rows


def _run_faults(
    out: Path, horizon: float | None, scenarios: tuple[str, ...]
) -> list[dict[str, Any]]:
    rows = []
    nominal = {}
    for run_name, (ck, ek) in RUNS.items():
        ref = run(
            builtin("paper"),
            ControllerConfig(kind=ck),
            EstimatorConfig(kind=ek),
            horizon=horizon,
            record_every=10,
        )
        nominal[run_name] = ref
    for name in scenarios:
        sc: Scenario = builtin(name)
        end = max(f.end for f in sc.faults)
        for run_name, (ck, ek) in RUNS.items():
            res = run(
                sc,
                ControllerConfig(kind=ck),
                EstimatorConfig(kind=ek),
                horizon=horizon,
                record_every=10,
            )
            m = res.metrics
            rec = res.records
            nom = nominal[run_name]
            recovery = None
            if not (res.diverged or nom.diverged):
                recovery = recovery_time(rec.t, rec.error[0], nom.records.error[0], end)
            rows.append(
                {
                    "scenario": name,
                    "run": run_name,
                    "faults": [f.to_dict() for f in sc.faults],
                    "iae": m["iae"],
                    "funnel_exit_steps": m["funnel_exit_steps_total"],
                    "max_sum_abs_error": m["max_sum_abs_error"],
                    "recovery_time": recovery,
                    "diverged": res.diverged,
                    "diverged_at": res.diverged_at,
                    "iae_without_fault": nom.metrics["iae"],
                    "funnel_exit_steps_without_fault": nom.metrics["funnel_exit_steps_total"],
                    "links": m["links"],
                }
            )
    from .report import json_safe

    atomic.write_text(out / "faults.json", json.dumps(json_safe(rows), indent=1, allow_nan=False))
    lines = [
        "# Faults: how each controller copes",
        "",
        "Recovery: seconds after the fault ends until the summed true error is back within "
        "max(0.1 m, 20 %) of the same controller's fault-free run for 10 s (never: not by the "
        "horizon). In brackets: the fault-free run.",
        "",
        "| scenario | run | IAE x+y+z [m s] | funnel exits | recovery [s] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        rec = "never" if r["recovery_time"] is None else f"{r['recovery_time']:.1f}"
        if r["diverged"]:
            rec = f"diverged at {r['diverged_at']:.1f} s"
        lines.append(
            f"| {r['scenario']} | {r['run']} | {sum(r['iae'].values()):.1f} "
            f"({sum(r['iae_without_fault'].values()):.1f}) | {r['funnel_exit_steps']} "
            f"({r['funnel_exit_steps_without_fault']}) | {rec} |"
        )
    atomic.write_text(out / "faults.md", "\n".join(lines) + "\n")
    return rows
