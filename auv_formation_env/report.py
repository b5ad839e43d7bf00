"""The paper reproduction: four runs of the paper scenario, Table 5 and the claims of Section 5.

Runs (the keys of ``metrics.json``):

``ppc_rsiop``
    The paper's protocol: PPC with the RSIOP predictor.
``ppc_delayed``
    PPC with the newest received samples as they are.
``ppc_oracle``
    PPC with the true neighbour states (an upper bound).
``backstepping_delayed``
    The paper's comparison: backstepping without the predictor.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from . import atomic
from .controllers import ControllerConfig
from .estimators import EstimatorConfig
from .runner import RunResult, run
from .scenario import Scenario

__all__ = [
    "RUNS",
    "PAPER_TABLE5",
    "LEGACY_FILES",
    "reproduce",
    "claims",
    "render_report",
    "write_outputs",
    "json_safe",
]

#: The files ``reproduce`` writes (patterns; older sets without a manifest are cleaned by them).
LEGACY_FILES = ("metrics.json", "report.md", "fig*.png", "ppc_delayed_formation_errors.png")


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no NaN or inf)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


#: run name -> (controller kind, estimator kind)
RUNS = {
    "ppc_rsiop": ("ppc", "rsiop"),
    "ppc_delayed": ("ppc", "delayed"),
    "ppc_oracle": ("ppc", "oracle"),
    "backstepping_delayed": ("backstepping", "delayed"),
}

#: Table 5 of the paper: IAE [m s] and max of sum |e| [m] per axis.
PAPER_TABLE5 = {
    "proposed": {"iae": (1237.49, 1252.75, 612.64), "max": (7.43, 6.0, 4.0)},
    "backstepping": {"iae": (2989.0, 5646.97, 1056.65), "max": (9.66, 15.61, 4.0)},
}

AXES = ("x", "y", "z")


def reproduce(
    scenario: Scenario,
    horizon: float | None = None,
    controller: ControllerConfig | None = None,
    estimator: EstimatorConfig | None = None,
    record_every: int = 1,
    progress: bool = False,
) -> dict[str, RunResult]:
    """The four runs of :data:`RUNS` on ``scenario`` (settings other than the kinds shared)."""
    controller = ControllerConfig() if controller is None else controller
    estimator = EstimatorConfig() if estimator is None else estimator
    out = {}
    items = list(RUNS.items())
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(items, desc="reproduce", unit="run")
    for name, (ck, ek) in items:
        if bar is not None:
            bar.set_postfix_str(name)
        ctl = _replace(controller, kind=ck)
        est = _replace(estimator, kind=ek)
        out[name] = run(
            scenario, ctl, est, horizon=horizon, record_every=record_every, progress=progress
        )
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return out


def _replace(cfg, **kw):
    from dataclasses import replace

    return replace(cfg, **kw)


def _max_step_change(result: RunResult) -> list[float]:
    a = result.records.applied[0]
    if a.shape[0] < 2:
        return [0.0, 0.0, 0.0]
    return [float(v) for v in np.abs(np.diff(a, axis=0)).max(axis=(0, 1))]


def claims(results: dict[str, RunResult], scenario: Scenario) -> list[dict[str, Any]]:
    """Each claim of Section 5 beside the measured figure, with a reproduced flag."""
    m = results["ppc_rsiop"].metrics
    out = []
    pred = [v["both"] for v in m["prediction_settling_time"].values()]
    worst = None if any(p is None for p in pred) else max(pred, default=0.0)
    per_link = ", ".join(
        f"{k}: {_fmt(v)}" for k, v in zip(m["prediction_settling_time"], pred, strict=True)
    )
    out.append(
        {
            "claim": "Prediction errors settle within about 10 s",
            "rule": "every link's position error stays within 0.1 m and velocity error within "
            "0.05 m/s after at most 12 s",
            "measured": f"last link settles at {_fmt(worst)} s (per link: {per_link})",
            "reproduced": worst is not None and worst <= 12.0,
        }
    )
    st = m["settling_time"]
    worst_st = None if any(v is None for v in st.values()) else max(st.values())
    exits = m["funnel_exit_steps_total"]
    out.append(
        {
            "claim": "Formation errors settle within 16 s and stay inside the funnel",
            "rule": "every AUV within +-0.1 m on every axis after 16 s, and zero funnel exits",
            "measured": f"settling (x, y, z) = {_fmt3(st)} s; funnel exits: {exits} AUV-steps "
            f"({m['funnel_exit_steps']})",
            "reproduced": worst_st is not None and worst_st <= 16.0 and exits == 0,
        }
    )
    ss = m["steady_state_max_abs_error"]
    out.append(
        {
            "claim": "Steady-state formation error below 0.1 m on each axis",
            "rule": f"max |e| over AUVs for t >= {m['steady_state_from']:g} s below 0.1 m",
            "measured": f"(x, y, z) = {_fmt3(ss, 4)} m",
            "reproduced": all(v is not None and v < 0.1 for v in ss.values()),
        }
    )
    lim = np.array(scenario.actuators[0].u_max)
    mx = np.array(list(m["max_abs_input"].values()))
    sat = m["saturated_fraction"]
    dmax = _max_step_change(results["ppc_rsiop"])
    rel = [float(d / v) for d, v in zip(dmax, lim, strict=True)]
    d_or = _max_step_change(results["ppc_oracle"])
    tv_or = [round(v, 1) for v in results["ppc_oracle"].metrics["input_total_variation"].values()]
    out.append(
        {
            "claim": "Inputs never exceed the limits and are smooth",
            "rule": "applied |T| <= limit, and the largest change between records below 10% of "
            "the limit",
            "measured": f"max |T| = {mx.round(2).tolist()} (limits {lim.tolist()}); commands "
            f"beyond the limit {[round(100 * v, 2) for v in sat.values()]} % of the time; "
            f"largest change between records {[round(d, 2) for d in dmax]} "
            f"({[round(100 * r, 1) for r in rel]} % of the limits; with true neighbours "
            f"{[round(d, 2) for d in d_or]}); total variation "
            f"{[round(v, 1) for v in m['input_total_variation'].values()]} (with true "
            f"neighbours {tv_or})",
            "reproduced": bool(np.all(mx <= lim + 1e-9)) and max(rel) < 0.10,
        }
    )
    bs = results["backstepping_delayed"].metrics["iae"]
    ratio = {ax: bs[ax] / m["iae"][ax] if m["iae"][ax] > 0 else math.inf for ax in AXES}
    out.append(
        {
            "claim": "Backstepping without the predictor is clearly worse",
            "rule": "IAE(backstepping_delayed) / IAE(ppc_rsiop) >= 1.5 on every axis "
            "(paper: 2.42, 4.51, 1.72)",
            "measured": f"ratios (x, y, z) = {_fmt3(ratio)}",
            "reproduced": all(v >= 1.5 for v in ratio.values()),
        }
    )
    orc = results["ppc_oracle"].metrics["iae"]
    q = {ax: m["iae"][ax] / orc[ax] if orc[ax] > 0 else math.inf for ax in AXES}
    out.append(
        {
            "claim": "(library target) the predictor acts almost as if it knew the truth",
            "rule": "IAE(ppc_rsiop) / IAE(ppc_oracle) <= 1.25 on every axis",
            "measured": f"ratios (x, y, z) = {_fmt3(q)}",
            "reproduced": all(v <= 1.25 for v in q.values()),
        }
    )
    # a claim on a run that diverged is not reproduced, whatever its figures up to there say
    needs = [
        ("ppc_rsiop",), ("ppc_rsiop",), ("ppc_rsiop",), ("ppc_rsiop", "ppc_oracle"),
        ("ppc_rsiop", "backstepping_delayed"), ("ppc_rsiop", "ppc_oracle"),
    ]  # fmt: skip
    for c, runs in zip(out, needs, strict=True):
        gone = [r for r in runs if results[r].diverged]
        if gone:
            c["measured"] += "; " + ", ".join(
                f"run {r} diverged at t = {results[r].diverged_at:.2f} s" for r in gone
            )
            c["reproduced"] = False
        c["reproduced"] = bool(c["reproduced"])
    return out


def _fmt(v, nd: int = 2) -> str:
    return "never" if v is None else f"{v:.{nd}f}"


def _fmt3(d: dict, nd: int = 2) -> str:
    return "(" + ", ".join(_fmt(d[ax], nd) for ax in AXES) + ")"


def render_report(
    results: dict[str, RunResult], scenario: Scenario, figures: list[str], wall: dict[str, float]
) -> str:
    """The markdown report: Table 5 side by side, the claims, and every run's metrics."""
    cl = claims(results, scenario)
    lines = [
        "# Reproduction of the paper's Section 5",
        "",
        f"Scenario `{scenario.name}`, horizon {results['ppc_rsiop'].params['horizon']:g} s, "
        f"dt {scenario.dt:g} s. All metrics use the TRUE formation errors. Generated by "
        "`auv-formation reproduce`.",
        "",
    ]
    gone = [name for name, res in results.items() if res.diverged]
    if gone:
        lines += [
            "**Diverged runs** (their metrics cover the run up to the divergence): "
            + ", ".join(f"{n} at t = {results[n].diverged_at:.2f} s" for n in gone),
            "",
        ]
    lines += [
        "## Table 5",
        "",
        "IAE [m s] and max of the sum of |e| over AUVs [m] per axis. The paper does not state its "
        "horizon or sampling, so compare the ratios and the maxima (docs/model.md, Section 5).",
        "",
        "| run | IAE x | IAE y | IAE z | max x | max y | max z |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, key in (("paper: proposed", "proposed"), ("paper: backstepping", "backstepping")):
        t = PAPER_TABLE5[key]
        lines.append(f"| {label} | " + " | ".join(f"{v:g}" for v in (*t["iae"], *t["max"])) + " |")
    for name, res in results.items():
        m = res.metrics
        vals = [m["iae"][a] for a in AXES] + [m["max_sum_abs_error"][a] for a in AXES]
        lines.append(f"| ours: {name} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    p, b = PAPER_TABLE5["proposed"]["iae"], PAPER_TABLE5["backstepping"]["iae"]
    ours_p = results["ppc_rsiop"].metrics["iae"]
    ours_b = results["backstepping_delayed"].metrics["iae"]
    lines += [
        "",
        "IAE ratio backstepping / proposed: paper "
        + ", ".join(f"{bb / pp:.2f}" for pp, bb in zip(p, b, strict=True))
        + "; ours "
        + ", ".join(f"{ours_b[a] / ours_p[a]:.2f}" for a in AXES)
        + " (x, y, z).",
        "",
        "## Claims of Section 5",
        "",
        "| claim | rule | measured | reproduced |",
        "|---|---|---|---|",
    ]
    for c in cl:
        lines.append(
            f"| {c['claim']} | {c['rule']} | {c['measured']} | "
            f"{'yes' if c['reproduced'] else '**no**'} |"
        )
    lines += ["", "## Runs", ""]
    for name, res in results.items():
        m = res.metrics
        mx = ", ".join(f"{v:.2f}" for v in m["max_abs_input"].values())
        lines += [
            f"### {name}",
            "",
            f"- settling time into +-0.1 m (x, y, z): {_fmt3(m['settling_time'])} s",
            f"- steady-state max |e| (t >= {m['steady_state_from']:g} s): "
            f"{_fmt3(m['steady_state_max_abs_error'], 4)} m",
            f"- funnel exits (AUV-steps): {m['funnel_exit_steps']}",
            f"- max |applied input| (T1, T4, T5): {mx}",
            f"- saturated fraction: {m['saturated_fraction']}",
            f"- stepping time: {wall.get(name, 0.0):.3f} s",
            "",
        ]
    lines += ["## Figures", ""] + [f"- `{f}`" for f in figures] + [""]
    lines += [
        "## Settings",
        "",
        "```json",
        json.dumps(results["ppc_rsiop"].params, indent=1),
        "```",
        "",
    ]
    return "\n".join(lines)


def write_outputs(
    results: dict[str, RunResult],
    scenario: Scenario,
    out: Path,
    figures: bool = True,
    output_set: atomic.OutputSet | None = None,
) -> dict[str, Any]:
    """Write ``metrics.json``, the figures and ``report.md`` into ``out`` as one output set
    (:class:`~auv_formation_env.atomic.OutputSet`: they appear together with a manifest, and
    files of an earlier set that this one lacks are removed). With ``output_set``, they are
    staged into it and the caller commits it."""
    own = output_set is None
    oset = atomic.OutputSet(out, "reproduce", LEGACY_FILES) if own else output_set
    try:
        doc = _write_outputs(results, scenario, oset.staging, figures)
        if own:
            oset.commit({"diverged": [n for n, r in results.items() if r.diverged]})
    finally:
        if own and not oset.committed:
            oset.abort()
    return doc


def _write_outputs(
    results: dict[str, RunResult], scenario: Scenario, out: Path, figures: bool
) -> dict[str, Any]:
    from . import plotting

    doc = {
        "runs": {
            name: {**res.metrics, "params": res.params, "link_names": res.links}
            for name, res in results.items()
        },
        "claims": claims(results, scenario),
        "units": {
            "iae": "m s",
            "max_sum_abs_error": "m",
            "settling_time": "s",
            "steady_state_max_abs_error": "m",
            "max_abs_input": "N, N m, N m",
            "input_total_variation": "N, N m, N m",
            "prediction_settling_time": "s",
        },
    }
    doc = json_safe(doc)
    atomic.write_text(out / "metrics.json", json.dumps(doc, indent=1, allow_nan=False))
    files: list[str] = []
    if figures:
        main, bs = results["ppc_rsiop"], results["backstepping_delayed"]
        files += [
            plotting.plot_trajectories(
                main, scenario, out / "fig06_trajectories.png", "PPC + RSIOP: trajectories"
            ).name,
            plotting.plot_prediction_errors(main, out / "fig07_prediction_position.png").name,
            plotting.plot_prediction_errors(
                main, out / "fig08_prediction_velocity.png", "velocity"
            ).name,
            plotting.plot_inputs(main, scenario, out / "fig09_inputs.png").name,
            plotting.plot_formation_errors(
                main, out / "fig10_formation_errors.png", "PPC + RSIOP: formation errors"
            ).name,
            plotting.plot_trajectories(
                bs, scenario, out / "fig11_backstepping_trajectories.png",
                "Backstepping without predictor: trajectories",
            ).name,
            plotting.plot_formation_errors(
                bs, out / "fig12_backstepping_formation_errors.png",
                "Backstepping without predictor: formation errors",
            ).name,
            plotting.plot_formation_errors(
                results["ppc_delayed"], out / "ppc_delayed_formation_errors.png",
                "PPC with raw delayed states: formation errors",
            ).name,
        ]  # fmt: skip
    wall = {name: res.wall_time for name, res in results.items()}
    atomic.write_text(out / "report.md", render_report(results, scenario, files, wall))
    return doc
