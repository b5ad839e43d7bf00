"""The RL-versus-PPC benchmark: a fixed suite of scenario tiers, >= 10 test episodes each.

    python -m baselines.benchmark --suite standard --out runs/benchmark

Test episodes are seeded from :data:`baselines.config.TEST_SEED_BASE` upwards, a range training
never draws from, so the split is fixed. Compares backstepping + delayed, PPC + delayed,
PPC + RSIOP, PPC + oracle (an upper bound) and residual RL policies (the shipped PPO policy by
default). Writes ``table.md`` (mean and 95 % CI), ``results.csv``, ``results.json`` and bar plots.
Each finished (tier, policy) cell is kept in ``out/cells/``: rerunning an interrupted suite with
the same arguments reuses them instead of recomputing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env import atomic

from . import scoring
from .benchmarl_policy import MARKER as BENCHMARL_MARKER
from .benchmarl_policy import exported_env_settings, is_benchmarl_policy
from .config import (
    BENCHMARK_CONTROLLERS,
    CONTROLLERS,
    GAP_BOUND,
    GAP_REFERENCE,
    REFERENCES,
    SHIPPED_GROUP,
    SPECIALISTS,
    TEST_SEED_BASE,
    TIERS,
    Tier,
    TrainConfig,
)
from .policy_io import policy_config_path, policy_train_config
from .ray_backend import evaluator
from .stats import aggregate, iqm, mean_ci95, per_episode

__all__ = [
    "Tier",
    "TIERS",
    "SUITES",
    "run_tier",
    "expand_policies",
    "gap_closed",
    "harmful_rows",
    "policy_tier",
    "reference_label",
    "shipped_specialists",
    "run_benchmark",
    "main",
]

#: Metrics with bootstrap aggregates (mean, median, IQM and their 95 % intervals) per cell.
AGGREGATED = ("iae_total", "iae_held_total", "funnel_exit_steps_held", "inside_funnel", "success")


def run_tier(
    tier: Tier, policy: str, episodes: int, seed: int, horizon: float, run_eval=None, **kw
) -> dict[str, Any]:
    """``episodes`` episodes of ``policy`` on ``tier``, from ``seed`` up, ``horizon`` [s]
    each, without traces: :func:`baselines.scoring.evaluate`'s result (or ``run_eval``'s, the
    same signature, e.g. :func:`baselines.ray_backend.evaluator`'s; ``kw`` go to it)."""
    return (run_eval or scoring.evaluate)(
        policy,
        tier.scenario(),
        episodes=episodes,
        seed=seed,
        horizon=horizon,
        randomize=tier.randomize,
        record=False,
        **kw,
    )


#: suite name -> (tiers, episodes per tier, horizon [s])
SUITES = {
    "standard": (list(TIERS), 50, 300.0),
    "quick": (["paper", "loss_50"], 2, 10.0),
}


def run_benchmark(
    suite: str = "standard",
    policies: list[str] | None = None,
    out: str | Path = "runs/benchmark",
    episodes: int | None = None,
    horizon: float | None = None,
    backend: str = "local",
    address: str | None = None,
    allow_pickle: bool = False,
    accept_default_settings: bool = False,
    controller_args: str | Path | None = None,
    extrapolate: bool = False,
) -> list[dict[str, Any]]:
    """Run a suite; returns one row per (tier, policy) and writes the outputs into ``out``.
    Learned policies load without unpickling unless ``allow_pickle``, and need their training
    ``config.json`` unless ``accept_default_settings``, and act only on the formation sizes
    they were trained on unless ``extrapolate`` (elsewhere their residual is off and the row
    says so) (:func:`baselines.scoring.evaluate`);
    Python controllers (``package.module:Class``) are built with ``controller_args`` (a TOML
    or JSON file), run on the local backend only."""
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; available: {sorted(SUITES)}")
    tiers, n_ep, hor = SUITES[suite]
    n_ep = n_ep if episodes is None else int(episodes)
    hor = hor if horizon is None else float(horizon)
    if policies is None:
        policies = list(BENCHMARK_CONTROLLERS)
        if _seed_models(SHIPPED_GROUP):
            policies.append(str(SHIPPED_GROUP))
        # the shipped specialists of this suite's tiers
        policies += [str(g) for g in shipped_specialists() if policy_tier(g) in tiers]
    # refuses what is neither a controller, a Python controller, a .zip nor a seed group
    expanded = expand_policies(policies, controller_args)
    for pol in policies:
        own = policy_tier(pol)
        if own is not None and own not in tiers:
            raise ValueError(
                f"{pol} is a specialist of tier {own!r}, which suite {suite!r} does not run "
                f"(its tiers: {', '.join(tiers)}); it would have no row. Use a suite with {own!r} "
                "(standard has every tier)"
            )
    python = [p for p, _, _ in expanded if scoring.is_python_controller(p)]
    if python and backend != "local":
        raise ValueError(
            f"Python controllers ({', '.join(python)}) run on the local backend only: their "
            "module is imported from this process's folder"
        )
    if controller_args is not None and not python:
        raise ValueError("controller_args is for Python controllers (package.module:Class)")
    out = Path(out)
    t_start = time.perf_counter()
    with atomic.OutputSet(out, "benchmark", LEGACY_FILES) as oset:  # --out writable: now
        rows = _run_cells(
            suite, tiers, expanded, out, n_ep, hor, backend, address, allow_pickle,
            accept_default_settings, controller_args, extrapolate,
        )  # fmt: skip
        harm = _write(rows, oset.staging, suite, hor)
        oset.commit()
    for h in harm:
        print(
            f"benchmark: WARNING: {h['policy']} is harmful on {h['tier']}: IQM held IAE "
            f"{h['iqm']:.1f} [{h['iqm_ci95'][0]:.1f}, {h['iqm_ci95'][1]:.1f}] is above its "
            f"reference {h['reference']}'s {h['reference_iqm']:.1f} "
            f"[{h['reference_iqm_ci95'][0]:.1f}, {h['reference_iqm_ci95'][1]:.1f}] beyond both "
            "intervals (worse than a zero residual)"
        )
    print(
        f"benchmark: suite {suite!r}, {len(tiers)} tiers x {len(policies)} policies x {n_ep} "
        f"episodes in {time.perf_counter() - t_start:.0f} s wall"
    )
    return rows


#: The files ``benchmark`` writes besides ``cells/`` (patterns, for sets without a manifest).
LEGACY_FILES = ("table.md", "results.csv", "results.json", "iae.png")


def _run_cells(
    suite, tiers, expanded, out, n_ep, hor, backend, address, allow_pickle,
    accept_default_settings, controller_args=None, extrapolate=False,
) -> list[dict[str, Any]]:  # fmt: skip
    """Every (tier, policy) cell of the rows ``expanded`` (:func:`expand_policies`), from
    ``out/cells`` when finished before."""
    # each policy's tier (a specialist's) and reference row, read from its config once
    own_tier = {pol: policy_tier(pol) for pol, _, _ in expanded}
    reference = {pol: reference_label(pol) for pol, _, _ in expanded}
    group_tier = {group: own_tier[pol] for pol, _, group in expanded if group is not None}
    rows = []
    for tname in tiers:
        tier = TIERS[tname]
        groups: dict[str, list[dict[str, Any]]] = {}
        for pol, label, group in expanded:
            if own_tier[pol] not in (None, tname):
                continue  # a specialist is scored on its own tier only
            python = scoring.is_python_controller(pol)
            key = _cell_key(suite, tier, pol, n_ep, hor, controller_args if python else None)
            key["accept_default_settings"] = bool(accept_default_settings)
            key["extrapolate"] = bool(extrapolate)
            cell = out / "cells" / f"{tname}__{key['id']}.json"
            row = _load_cell(cell, key)
            if row is None:
                t0 = time.perf_counter()
                trust = dict(
                    allow_pickle=allow_pickle,
                    accept_default_settings=accept_default_settings,
                    extrapolate=extrapolate,
                )
                res = run_tier(
                    tier,
                    pol,
                    n_ep,
                    TEST_SEED_BASE,
                    hor,
                    evaluator(backend, address),
                    **(dict(controller_args=controller_args) if python else trust),
                )
                row = {
                    "tier": tname,
                    "policy": label,
                    "summary": _with_aggregates(res),
                    "episodes": n_ep,
                    "training_seeds": 0 if pol in CONTROLLERS or python else 1,
                    "per_episode": {k: per_episode(res, k) for k in res["summary"]},
                    "wall_s": time.perf_counter() - t0,
                    "residual_off": res.get("residual_off"),
                }
                atomic.write_text(cell, json.dumps({"key": key, "row": row}, allow_nan=False))
            # the label of this run (a cell may be reused) and the reference it rides on
            row = dict(row, policy=label + off_label(row), reference=reference[pol])
            rows.append(row)
            _print_row(row)
            if group is not None:
                groups.setdefault(group, []).append(row)
        for group, members in groups.items():
            if len(members) > 1:
                agg = aggregate_seeds(members, group, specialist=group_tier[group])
                rows.append(dict(agg, reference=members[0]["reference"]))
                _print_row(rows[-1])
    return rows


#: The label's suffix of a learned row whose residual was off (outside its training sizes).
OFF_LABEL = " (residual off: N outside its training sizes)"


def off_label(row: dict[str, Any]) -> str:
    """:data:`OFF_LABEL` for a row whose residual was off (``row["residual_off"]``), else ""."""
    return OFF_LABEL if row.get("residual_off") else ""


def _print_row(row: dict[str, Any]) -> None:
    s = row["summary"]
    h = s["iae_held_total"]
    print(
        f"{row['tier']:12s} {row['policy']:40s} IQM held IAE {h['iqm']:9.1f} "
        f"[{h['iqm_ci95'][0]:.1f}, {h['iqm_ci95'][1]:.1f}]  success "
        f"{s['success']['mean']:.2f}  diverged {s['diverged']['mean']:.2f}",
        flush=True,
    )


def shipped_specialists() -> list[Path]:
    """The shipped specialist seed groups (:data:`baselines.config.SPECIALISTS`), by name."""
    if not SPECIALISTS.is_dir():
        return []
    return [g for g in sorted(SPECIALISTS.iterdir()) if _seed_models(g)]


def policy_tier(policy: str | Path) -> str | None:
    """The tier a learned policy is a specialist of (its training config's ``tier``; for a seed
    group, its seeds' one tier), or None: a controller, a generalist, or a policy without a
    training config. ``ValueError`` when a group's seeds were trained on different tiers."""
    path = Path(policy)
    if str(policy) in CONTROLLERS or scoring.is_python_controller(str(policy)):
        return None
    if path.is_dir() and not is_benchmarl_policy(path):
        tiers = {policy_tier(m) for m in _seed_models(path)}
        if len(tiers) > 1:
            raise ValueError(
                f"the seeds of {path} were trained on different tiers {sorted(map(str, tiers))}: "
                "a seed group is one design on one distribution"
            )
        return tiers.pop() if tiers else None
    cfg = policy_train_config(path)
    return None if cfg is None else cfg.tier


#: The label suffix of a policy that observes its estimators' errors (``oracle_slots``).
ORACLE_TAG = " (oracle observation: not on board)"


def _oracle_tag(policy: Path) -> str:
    """:data:`ORACLE_TAG` for a policy trained with ``oracle_slots`` (an upper reference, whose
    row must not pass for a policy one could ship), else ""."""
    cfg = policy_train_config(policy)
    return ORACLE_TAG if cfg is not None and cfg.oracle_slots else ""


def reference_label(policy: str | Path) -> str | None:
    """The row label of the reference controller a learned policy's residual rides on (its
    training config's ``reference``; the guarded one when it has no config), None for a
    controller: a learned row is *harmful* when it scores worse than this row."""
    if str(policy) in CONTROLLERS or scoring.is_python_controller(str(policy)):
        return None
    config = policy_config_path(policy)
    ref = "guarded"
    if config is not None and config.name == "config.json":
        ref = TrainConfig.load(config).reference
    elif config is not None:  # a BenchMARL export's policy.json
        ref = exported_env_settings(Path(policy)).get("reference", ref)
    name = REFERENCES[ref]
    return next(
        c.label for c in CONTROLLERS.values() if c.controller == name and c.estimator == "rsiop"
    )


def harmful_rows(rows: list[dict[str, Any]], metric: str = "iae_held_total") -> list[dict]:
    """The learned rows that do harm: whose IQM of ``metric`` is above their reference's (the
    controller their residual rides on, the same policy with a zero residual) beyond both 95 %
    intervals, i.e. the row's interval lies wholly above the reference's. Returns per such row
    its tier, label, IQM and interval, and the reference's."""
    out = []
    for tier in dict.fromkeys(r["tier"] for r in rows):
        here = {r["policy"]: r for r in rows if r["tier"] == tier}
        for label, r in here.items():
            ref = here.get(r.get("reference") or "")
            if r.get("training_seeds", 0) == 0 or ref is None:
                continue
            mine, theirs = r["summary"][metric], ref["summary"][metric]
            if mine["iqm_ci95"][0] > theirs["iqm_ci95"][1]:
                out.append(
                    {
                        "tier": tier,
                        "policy": label,
                        "iqm": mine["iqm"],
                        "iqm_ci95": list(mine["iqm_ci95"]),
                        "reference": ref["policy"],
                        "reference_iqm": theirs["iqm"],
                        "reference_iqm_ci95": list(theirs["iqm_ci95"]),
                    }
                )
    return out


def _seed_models(path: Path) -> list[Path]:
    """The members of a seed group directory, in seed order (empty if none): its
    ``seed_*/model.zip`` files (SB3), or else its ``seed_*/`` BenchMARL export directories."""
    if not path.is_dir():
        return []

    def order(p: Path) -> tuple[int, str]:
        seed_dir = p if p.is_dir() else p.parent
        tail = seed_dir.name.removeprefix("seed_")
        return (int(tail), "") if tail.isdigit() else (1 << 62, tail)

    zips = sorted(path.glob("seed_*/model.zip"), key=order)
    if zips:
        return zips
    return sorted((m.parent for m in path.glob(f"seed_*/{BENCHMARL_MARKER}")), key=order)


def expand_policies(
    policies: list[str], controller_args: str | Path | None = None
) -> list[tuple[str, str, str | None]]:
    """``(policy, row label, seed group's directory or None)`` for each benchmark row.

    A policy is a reference controller's name (:data:`baselines.config.CONTROLLERS`), a Python
    controller ``package.module:Class`` (:mod:`auv_formation_env.controller_api`, built with
    ``controller_args``; its row is labelled with its name or class name), a learned policy's
    ``.zip``, or a *seed group*: a directory of ``seed_K/model.zip`` (one training seed
    each), which gives one row per seed ("residual RL: NAME seed_K") and, for two or more seeds,
    an aggregate row over the seeds ("residual RL: NAME (K seeds)", :func:`aggregate_seeds`).
    A specialist (:func:`policy_tier`) is labelled so: "residual RL: NAME seed_K (specialist)"
    and "residual RL: NAME (specialist, K seeds)"; the benchmark scores it on its tier only.
    """
    out: list[tuple[str, str, str | None]] = []
    for pol in policies:
        path = Path(pol)
        if pol in CONTROLLERS:
            out.append((pol, CONTROLLERS[pol].label, None))
        elif scoring.is_python_controller(pol):
            from auv_formation_env.controller_api import controller_label, load_controller

            # imported here, once, for its label: a load error stops the run before any cell
            ctl = load_controller(pol, controller_args, search_cwd=True)
            out.append((pol, controller_label(ctl), None))
        elif is_benchmarl_policy(path):
            out.append((pol, "BenchMARL: " + path.name, None))
        elif path.is_dir():
            models = _seed_models(path)
            if not models:
                raise ValueError(
                    f"policy directory {pol} holds no seed_*/model.zip nor BenchMARL export; a "
                    f"policy is a controller ({', '.join(sorted(CONTROLLERS))}), a .zip file, a "
                    "BenchMARL export directory, or a directory of seed_K/model.zip or seed_K/ "
                    "exports"
                )
            tag = " (specialist)" if policy_tier(path) is not None else ""
            for m in models:
                kind = "BenchMARL" if m.is_dir() else "residual RL"
                label = f"{kind}: {path.name} {(m if m.is_dir() else m.parent).name}{tag}"
                label += _oracle_tag(m)
                out.append((str(m), label, str(path)))
        elif path.suffix == ".zip" and path.is_file():
            name = path.parent.name if path.stem == "model" else path.stem
            tag = " (specialist)" if policy_tier(path) is not None else ""
            out.append((pol, "residual RL: " + name + tag + _oracle_tag(path), None))
        else:
            raise ValueError(
                f"policy {pol!r} is not a controller ({', '.join(sorted(CONTROLLERS))}), a "
                "Python controller package.module:Class, an existing .zip file, or a directory "
                "of seed_K/model.zip"
            )
    labels = [label for _, label, _ in out]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ValueError(f"two policies give the same row label {dup}; name them apart")
    return out


def aggregate_seeds(
    members: list[dict[str, Any]], group: str, specialist: str | None = None
) -> dict[str, Any]:
    """The aggregate row of a seed group's rows on one tier: every metric's mean over all
    seeds' test episodes (equal episodes per seed, so also the mean of the seeds' means) with
    the pooled 95 % half-width, and for :data:`AGGREGATED` the median, IQM and their
    stratified-bootstrap intervals of the ``(episodes, seeds)`` matrix (strata = seeds,
    :func:`baselines.stats.aggregate`). ``seed_spread`` gives each aggregated metric's lowest and
    highest per-seed mean and IQM. ``group`` is the group's directory (its name labels the
    row); ``specialist`` the tier of a specialist group (labelled so), None for a generalist.
    When every seed's residual was off (the tier's N outside their training sizes), the seeds
    ran the same reference on the same episodes: the aggregate's summary is one seed's (pooling
    identical copies would narrow the intervals without any new sample)."""
    name = Path(group).name
    kind = "specialist, " if specialist is not None else ""
    n_ep = {m["episodes"] for m in members}
    if len(n_ep) != 1:
        raise ValueError(f"the seeds of {group} ran different episode counts {sorted(n_ep)}")
    keys = [k for k in members[0]["per_episode"] if all(k in m["per_episode"] for m in members)]
    summary: dict[str, dict[str, Any]] = {}
    spread: dict[str, dict[str, list[float]]] = {}
    for k in keys:
        mat = np.array([m["per_episode"][k] for m in members], dtype=float).T  # (episodes, seeds)
        summary[k] = {"mean": float(mat.mean()), "ci95": mean_ci95(mat.ravel())}
        if k in AGGREGATED:
            summary[k].update(_aggregate_fields(mat))
            means = mat.mean(axis=0)
            iqms = [iqm(col) for col in mat.T]
            spread[k] = {
                "mean": [float(means.min()), float(means.max())],
                "iqm": [float(min(iqms)), float(max(iqms))],
            }
    off = [m.get("residual_off") for m in members]
    if all(off):  # every seed ran the reference alone: one sample of episodes, not len(members)
        summary = dict(members[0]["summary"])
    oracle = all(ORACLE_TAG in m["policy"] for m in members)
    return {
        "tier": members[0]["tier"],
        "policy": f"residual RL: {name} ({kind}{len(members)} seeds)"
        + (ORACLE_TAG if oracle else "")
        + (OFF_LABEL if all(off) else ""),
        "residual_off": off[0] if all(off) else None,
        "summary": summary,
        "episodes": members[0]["episodes"],
        "training_seeds": len(members),
        "seeds": [m["policy"] for m in members],
        "seed_spread": spread,
        "per_episode": {k: [m["per_episode"][k] for m in members] for k in AGGREGATED},
        "wall_s": float(sum(m["wall_s"] for m in members)),
    }


def gap_closed(rows: list[dict[str, Any]], metric: str = "iae_held_total") -> list[dict]:
    """Per tier and learned row: the fraction of the gap between the guarded reference and the
    bound that the row's IQM of ``metric`` closes, ``(guarded - rl) / (guarded - bound)``
    (1: reaches the bound, 0: no better than the reference, < 0: worse), and its funnel exits
    against the reference's. Rows of tiers without both reference rows are skipped."""
    out = []
    for tier in dict.fromkeys(r["tier"] for r in rows):
        here = {r["policy"]: r for r in rows if r["tier"] == tier}
        ref = here.get(CONTROLLERS[GAP_REFERENCE].label)
        bound = here.get(CONTROLLERS[GAP_BOUND].label)
        if ref is None or bound is None:
            continue
        g, o = ref["summary"][metric]["iqm"], bound["summary"][metric]["iqm"]
        for label, r in here.items():
            if r.get("training_seeds", 0) == 0:
                continue
            v = r["summary"][metric]["iqm"]
            out.append(
                {
                    "tier": tier,
                    "policy": label,
                    "training_seeds": r["training_seeds"],
                    "gap_closed": (g - v) / (g - o) if g != o else float("nan"),
                    "iqm": v,
                    "reference_iqm": g,
                    "bound_iqm": o,
                    "exits_held": r["summary"]["funnel_exit_steps_held"]["mean"],
                    "reference_exits_held": ref["summary"]["funnel_exit_steps_held"]["mean"],
                }
            )
    return out


def _with_aggregates(res: dict[str, Any]) -> dict[str, Any]:
    """The evaluation's summary (``mean``, ``ci95`` half-width per metric) plus, for
    :data:`AGGREGATED`, ``median``, ``iqm`` and their 95 % stratified-bootstrap intervals
    ``mean_ci95``, ``median_ci95``, ``iqm_ci95`` (:func:`baselines.stats.aggregate`)."""

    out = {k: dict(v) for k, v in res["summary"].items()}
    for key in AGGREGATED:
        out[key].update(_aggregate_fields(np.array(per_episode(res, key))))
    return out


def _summary_from_episodes(values: dict[str, list[float]]) -> dict[str, Any]:
    """A cell's summary rebuilt from its per-episode values: what :func:`_with_aggregates`
    gives for the same episodes (a cached cell is checked against it)."""
    out: dict[str, Any] = {}
    for k, v in values.items():
        arr = np.asarray(v, dtype=float)
        out[k] = {"mean": float(np.mean(arr)), "ci95": mean_ci95(arr)}
    for key in AGGREGATED:
        out[key].update(_aggregate_fields(np.asarray(values[key], dtype=float)))
    return out


def _aggregate_fields(scores: np.ndarray) -> dict[str, Any]:
    """``median``, ``iqm`` and the 95 % intervals ``mean_ci95``, ``median_ci95``, ``iqm_ci95``
    of ``scores`` (``(runs,)`` or ``(runs, strata)``, :func:`baselines.stats.aggregate`)."""
    agg = aggregate(scores)
    return {
        "median": agg["median"]["value"],
        "iqm": agg["iqm"]["value"],
        "mean_ci95": agg["mean"]["ci95"],
        "median_ci95": agg["median"]["ci95"],
        "iqm_ci95": agg["iqm"]["ci95"],
    }


#: Revision of what a cell stores (3: ``iae_held_total``, ``funnel_exit_steps_held``; 4: the
#: guarded reference, success, funnel fractions, recoveries, bootstrap aggregates; 5: every
#: metric per episode, for the aggregates over training seeds; 6: a learned policy's key without
#: its path); older cells are recomputed.
CELL_METRICS = 6


def _cell_key(
    suite: str,
    tier: Tier,
    policy: str,
    episodes: int,
    horizon: float,
    controller_args: str | Path | None = None,
) -> dict:
    """What a finished (tier, policy) cell depends on (:mod:`baselines.digest`): the tier's
    whole definition and its scenario's content, the policy (a file and its training config by
    digest), the episodes, seeds, horizon and the code."""
    from .digest import policy_digest
    from .policy_io import policy_config_path

    if scoring.is_python_controller(policy):
        from .digest import controller_digest

        pol = controller_digest(policy, controller_args)
        both = (str(pol["source_sha256"]) + str(pol["args_sha256"])).encode()
        ident = f"{policy.replace(':', '.')}-{hashlib.sha256(both).hexdigest()[:16]}"
        return _key(suite, tier, pol, episodes, horizon, ident)
    config = None if policy in CONTROLLERS else policy_config_path(policy)
    pol = policy_digest(policy, config)
    ident = policy
    if "sha256" in pol:
        # a learned policy is its content, not the path it was named by (an absolute and a
        # relative path to one file share the cell file, so they must share the key)
        pol = {k: v for k, v in pol.items() if k != "name"}
        both = (pol["sha256"] + str(pol["config_sha256"])).encode()
        ident = f"{Path(policy).parent.name}-{hashlib.sha256(both).hexdigest()[:16]}"
    return _key(suite, tier, pol, episodes, horizon, ident)


def _key(suite: str, tier: Tier, pol: dict, episodes: int, horizon: float, ident: str) -> dict:
    from .digest import code_digest, scenario_digest

    return {
        "suite": suite,
        "tier": tier.name,
        "definition": repr(tier),
        "scenario": scenario_digest(tier.scenario()),
        "policy": pol,
        "episodes": episodes,
        "seed": TEST_SEED_BASE,
        "horizon": horizon,
        "code": code_digest(),
        "metrics": CELL_METRICS,
        "id": ident.replace("/", "_"),
    }


def _load_cell(path: Path, key: dict) -> dict | None:
    """A finished cell of an earlier, interrupted run of the same suite (None to compute it: no
    such cell, other settings, or a cell file that is not one, which is reported)."""
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
        if doc.get("key") != key:
            return None
        row = doc["row"]
        if not (isinstance(row, dict) and isinstance(row["summary"]["iae_total"]["mean"], float)):
            raise ValueError("no summary")
        per = row["per_episode"]
        missing = sorted({*AGGREGATED, "success", "diverged"} - set(per))
        if missing:
            raise ValueError(f"no episodes of {missing}")
        want = json.loads(json.dumps(_summary_from_episodes(per)))
        if row["summary"] != want:
            bad = sorted(k for k in want if row["summary"].get(k) != want[k])
            raise ValueError(f"its summary of {bad[:4]} does not match its episodes")
        return row
    except (OSError, ValueError, AttributeError, KeyError, TypeError) as exc:
        print(f"benchmark: ignoring the unreadable cell {path} ({exc!r}); recomputing it")
        return None


def _write(rows: list[dict[str, Any]], out: Path, suite: str, horizon: float) -> list[dict]:
    """Write ``results.json``, ``results.csv``, ``table.md`` and ``iae.png`` of ``rows`` into
    ``out``; returns the harmful rows (:func:`harmful_rows`) it marked."""
    gaps = gap_closed(rows)
    by_row = {(g["tier"], g["policy"]): g for g in gaps}
    rows = [
        dict(r, gap_closed=by_row[(r["tier"], r["policy"])]["gap_closed"])
        if (r["tier"], r["policy"]) in by_row
        and np.isfinite(by_row[(r["tier"], r["policy"])]["gap_closed"])
        else r
        for r in rows
    ]
    harm = harmful_rows(rows)
    flagged = {(h["tier"], h["policy"]) for h in harm}
    rows = [
        dict(r, harmful=(r["tier"], r["policy"]) in flagged) if r.get("training_seeds") else r
        for r in rows
    ]
    atomic.write_text(out / "results.json", json.dumps(rows, indent=1, allow_nan=False))
    keys = [
        "iae_x",
        "iae_y",
        "iae_z",
        "iae_total",
        "iae_held_total",
        "funnel_exit_steps",
        "funnel_exit_steps_held",
        "mean_return",
        "cost",
        "diverged",
        "success",
        "inside_funnel",
        "inside_funnel_steady",
        "recoveries",
    ]
    agg = [(k, a) for k in AGGREGATED for a in ("median", "iqm")]
    header = (
        ["tier", "policy", "episodes", "training_seeds"]
        + [f"{k}_{s}" for k in keys for s in ("mean", "ci95")]
        + [f"{k}_{a}{end}" for k, a in agg for end in ("", "_ci95_low", "_ci95_high")]
    )
    body = [
        [r["tier"], r["policy"], r["episodes"], r.get("training_seeds", 0)]
        + [r["summary"][k][s] for k in keys for s in ("mean", "ci95")]
        + [v for k, a in agg for v in (r["summary"][k][a], *r["summary"][k][f"{a}_ci95"])]
        for r in rows
    ]
    atomic.write_csv(out / "results.csv", header, body)
    lines = [
        f"Suite `{suite}`: {rows[0]['episodes']} test episodes per tier (seeds from "
        f"{TEST_SEED_BASE}), {horizon:g} s each. IAE is the sum over AUVs and axes of the "
        "integral of the TRUE |e| [m s]; 'held' holds a diverged formation's last true error to "
        "the horizon (so diverging early does not score better). IQM: interquartile mean, with "
        "its 95 % stratified-bootstrap interval (rliable's method). Success: the formation never "
        "diverges and every AUV's true error is inside its funnel for >= 95 % of the time after "
        "60 s. Inside: fraction of AUV-time inside the funnel. Exits held: AUV-steps (0.01 s) "
        "outside the funnel. Recoveries: funnel re-initialisations of the guarded controller.",
        "",
        "| tier | policy | IQM IAE held [m s] | mean IAE held [m s] | success | inside "
        "| exits held | recoveries | diverged |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["summary"]
        h = s["iae_held_total"]
        mark = " (**harmful**)" if r.get("harmful") else ""
        lines.append(
            f"| {r['tier']} | {r['policy']}{mark} | {h['iqm']:.1f} [{h['iqm_ci95'][0]:.1f}, "
            f"{h['iqm_ci95'][1]:.1f}] | {h['mean']:.1f} +- {h['ci95']:.1f} | "
            f"{s['success']['mean']:.2f} | {s['inside_funnel']['mean']:.3f} | "
            f"{s['funnel_exit_steps_held']['mean']:.0f} | {s['recoveries']['mean']:.1f} | "
            f"{s['diverged']['mean']:.2f} |"
        )
    if harm:
        lines += [
            "",
            "**Harmful rows**: these learned rows score worse than their own reference "
            "(the controller their residual rides on, i.e. a zero residual) beyond both 95 % "
            "intervals of the IQM held IAE. Do not ship them for these tiers.",
            "",
            "| tier | policy | IQM IAE held [m s] | reference | reference IQM [m s] |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {h['tier']} | {h['policy']} | {h['iqm']:.1f} [{h['iqm_ci95'][0]:.1f}, "
            f"{h['iqm_ci95'][1]:.1f}] | {h['reference']} | {h['reference_iqm']:.1f} "
            f"[{h['reference_iqm_ci95'][0]:.1f}, {h['reference_iqm_ci95'][1]:.1f}] |"
            for h in harm
        ]
    if gaps:
        lines += [
            "",
            "Gap closed: the fraction of the gap between PPC + RSIOP (guarded) and PPC + oracle "
            "(bound) that a learned row's IQM held IAE closes, (guarded - RL) / (guarded - bound); "
            "1 reaches the bound, 0 is no better than the reference, negative is worse. Exits: "
            "the row's mean held funnel-exit steps against the guarded reference's.",
            "",
            "| tier | policy | training seeds | gap closed | exits held (RL / guarded) |",
            "|---|---|---|---|---|",
        ]
        for g in gaps:
            lines.append(
                f"| {g['tier']} | {g['policy']} | {g['training_seeds']} | "
                f"{g['gap_closed']:.2f} | {g['exits_held']:.0f} / {g['reference_exits_held']:.0f} |"
            )
    atomic.write_text(out / "table.md", "\n".join(lines) + "\n")
    grouped = {s for r in rows for s in r.get("seeds", ())}
    _figure([r for r in rows if r["policy"] not in grouped], out / "iae.png")
    return harm


def _figure(rows: list[dict[str, Any]], path: Path) -> None:
    """IQM held IAE per tier and policy with the 95 % interval as error bars (log scale), on a
    private figure (the process's matplotlib backend is left alone)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    tiers = list(dict.fromkeys(r["tier"] for r in rows))
    pols = list(dict.fromkeys(r["policy"] for r in rows))
    fig = Figure(figsize=(max(8, 1.3 * len(tiers)), 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    width = 0.8 / len(pols)
    for k, pol in enumerate(pols):
        # a specialist has a row on its own tier only: a bar where the policy has a row
        mine = {r["tier"]: r["summary"]["iae_held_total"] for r in rows if r["policy"] == pol}
        at = np.array([i for i, t in enumerate(tiers) if t in mine])
        vals = [mine[tiers[i]] for i in at]
        mid = np.array([v["iqm"] for v in vals])
        lo = np.array([v["iqm_ci95"][0] for v in vals])
        hi = np.array([v["iqm_ci95"][1] for v in vals])
        ax.bar(
            at + k * width,
            mid,
            width,
            # a bootstrap percentile interval need not contain the point estimate (the IQM of a
            # resample is biased where the runs diverge): a bar never gets a negative error bar
            yerr=np.clip(np.vstack([mid - lo, hi - mid]), 0.0, None),
            label=pol,
        )
    ax.set_xticks(np.arange(len(tiers)) + 0.4 - width / 2)
    ax.set_xticklabels(tiers, rotation=20)
    ax.set_yscale("log")
    ax.set_ylabel("IQM IAE held [m s] (log), 95 % CI")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=100)


def build_parser(prog: str = "benchmark") -> argparse.ArgumentParser:
    from auv_formation_env.cli import HelpFormatter, add_controller_flags

    from .policy_io import PICKLE_WARNING, add_policy_flags

    p = argparse.ArgumentParser(
        prog=prog,
        description="RL versus the reference controllers: every tier of a suite, test "
        "episodes from seeds training never draws (table.md, results.csv, results.json, "
        "iae.png).",
        epilog=PICKLE_WARNING + "\n\nexample:\n  " + prog + " --suite quick --out runs/bench-quick",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--suite",
        default="standard",
        choices=sorted(SUITES),
        help="standard: 8 tiers, 50 episodes of 300 s each; quick: 2 tiers, 2 episodes of 10 s "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output directory (table.md, results.csv, results.json, iae.png, cells/)",
    )
    p.add_argument(
        "--policy",
        action="append",
        default=None,
        help="a policy to score beside the reference rows: a learned policy's .zip, a "
        "directory of seed_K/model.zip (one row per seed and one over the seeds), or a Python "
        "controller package.module:Class (docs/controllers.md; importing it runs its code); "
        "repeatable (default: the shipped seed group baselines/policies/ppo_guarded_iae)",
    )
    add_controller_flags(p, oracle=False)
    p.add_argument(
        "--episodes", type=int, default=None, help="test episodes per tier (default: the suite's)"
    )
    p.add_argument(
        "--horizon", type=float, default=None, help="episode length [s] (default: the suite's)"
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: one batched core per cell; ray: Ray tasks (the distributed extra) "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address, e.g. ray://HEAD:10001 (backend ray; default: start Ray locally)",
    )
    add_policy_flags(p)
    return p


def main(argv=None, prog: str = "benchmark") -> int:
    args = build_parser(prog).parse_args(argv)
    policies = None
    if args.policy:  # the reference rows, then the named policies (each once)
        policies = list(dict.fromkeys([*BENCHMARK_CONTROLLERS, *args.policy]))
    run_benchmark(
        args.suite, policies, args.out, args.episodes, args.horizon, args.backend, args.address,
        allow_pickle=args.allow_pickle, accept_default_settings=args.accept_default_settings,
        controller_args=args.controller_args, extrapolate=args.extrapolate,
    )  # fmt: skip
    print(f"wrote {args.out}/table.md, results.csv, results.json, iae.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
