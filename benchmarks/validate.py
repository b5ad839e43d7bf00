"""Score training designs on a validation split, so that choosing one never looks at test seeds.

The benchmark's test episodes start at :data:`baselines.config.TEST_SEED_BASE` (1e9); training
formations start at their run's seed and draw later episodes from seeded streams. This script
runs the benchmark's tiers on episodes seeded from :data:`VALIDATION_SEED_BASE` (5e8), a third
range, and prints per tier the IQM held IAE, the mean held funnel-exit steps and the fraction of
the gap between the guarded reference and the bound that each learned policy closes (the
benchmark's "gap closed", :func:`baselines.benchmark.gap_closed`)::

    python benchmarks/validate.py --out runs/validation --episodes 10 \\
        --tiers paper long_delays currents_3x n8 combined --policy runs/pilotA/model.zip

Cells are kept in ``--out`` (one JSON per tier and policy, keyed by episodes and horizon, and for
a learned policy by its file's content digest); delete them after changing the simulation.

``--select SEED_DIR`` picks a training run's checkpoint by the validation split (early stopping):
every ``SEED_DIR/checkpoints/*_steps.zip`` and the final model are scored on
:data:`SELECT_TIERS`; the one with the highest mean gap closed becomes ``SEED_DIR/model.zip``
(with its ``model.vecnormalize.json``); the final model is kept as ``model_final.zip``, and
``selection.json`` records every candidate's scores and the choice::

    python benchmarks/validate.py --out runs/validation \\
        --select baselines/policies/ppo_guarded_iae/seed_0

A specialist (``train --tier NAME``) is selected on its own tier's validation episodes;
``--tier NAME`` selects on that tier instead.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from baselines.benchmark import AGGREGATED, TIERS, gap_closed, run_tier
from baselines.benchmarl_policy import is_benchmarl_policy
from baselines.config import (
    CONTROLLERS,
    GAP_BOUND,
    GAP_REFERENCE,
    VALIDATION_SEED_BASE,
    TrainConfig,
)
from baselines.digest import policy_digest
from baselines.policy_io import policy_sizes
from baselines.rundir import checkpoint_steps, companion_file
from baselines.stats import iqm, per_episode

#: The reference rows of every tier: the two ends of the "gap closed".
REFERENCES = (GAP_REFERENCE, GAP_BOUND)
#: The tiers a checkpoint is selected on: the randomised ones of four AUVs (what training draws
#: from) and n8. Not ``paper``: its episodes are all the paper's one scenario, the same as its
#: test episodes, so scoring on it would select on the test. Not n16 and combined: the cost.
SELECT_TIERS = ("loss_20", "loss_50", "long_delays", "currents_3x", "n8")


def _digest(policy: str) -> str:
    """A controller's name, or the content digest of a policy (its file's, or every file's of
    a BenchMARL export directory: :func:`baselines.digest.policy_digest`)."""
    if policy in CONTROLLERS:
        return policy
    return policy_digest(policy)["sha256"][:16]


def cell(
    tier: str, policy: str, episodes: int, horizon: float, out: Path, extrapolate: bool = False
) -> dict:
    """One (tier, policy) cell on the validation split: per-episode held IAE and exits. A
    learned policy's residual is off on a tier whose N its training never had, unless
    ``extrapolate`` (:func:`baselines.scoring.evaluate`)."""
    key = {"tier": tier, "policy": _digest(policy), "episodes": episodes, "horizon": horizon}
    sizes = None if policy in CONTROLLERS else policy_sizes(policy)
    off = not extrapolate and sizes is not None and TIERS[tier].n_auv not in sizes
    if off:  # (a cell without this entry had the residual on)
        key["residual_off"] = True
    name = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    path = out / f"{tier}__{name}.json"
    if path.exists():
        doc = json.loads(path.read_text())
        if doc["key"] == key:
            return doc["row"]
    t0 = time.perf_counter()
    res = run_tier(
        TIERS[tier], policy, episodes, VALIDATION_SEED_BASE, horizon, extrapolate=extrapolate
    )
    per = {k: per_episode(res, k) for k in AGGREGATED}
    row = {
        "tier": tier,
        "policy": CONTROLLERS[policy].label if policy in CONTROLLERS else f"residual RL: {policy}",
        "training_seeds": 0 if policy in CONTROLLERS else 1,
        "residual_off": res.get("residual_off"),
        "summary": {
            k: {"iqm": iqm(np.array(v)), "mean": float(np.mean(v))} for k, v in per.items()
        },
        "wall_s": time.perf_counter() - t0,
    }
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "row": row}))
    return row


def selection_tiers(seed_dir: Path, tier: str | None = None) -> tuple[str, ...]:
    """The tiers a run's checkpoints are selected on: ``tier`` if given, else the run's own
    tier (a specialist, ``TrainConfig.tier``), else :data:`SELECT_TIERS` (a generalist)."""
    if tier is None:
        tier = TrainConfig.load(seed_dir / "config.json").tier
    if tier is None:
        return SELECT_TIERS
    if tier not in TIERS:
        raise KeyError(f"unknown tier {tier!r}; tiers: {', '.join(TIERS)}")
    return (tier,)


def select(
    seed_dir: Path,
    out: Path,
    episodes: int = 10,
    horizon: float = 300.0,
    tier: str | None = None,
) -> dict:
    """Early stopping on the validation split: score every checkpoint of ``seed_dir`` and its
    final model on :func:`selection_tiers` (the run's tier for a specialist, else
    :data:`SELECT_TIERS`) and make the best one ``seed_dir/model.zip`` (module docstring). The
    candidates act on every selection tier, also outside their training sizes (n8 for a
    generalist of four AUVs), as the shipped seeds' selection did.
    Returns the record written to ``selection.json``."""
    final = seed_dir / "model_final.zip"
    if not final.exists():  # first selection: keep the final model under its own name
        if not (seed_dir / "model.zip").is_file():
            raise FileNotFoundError(f"{seed_dir} has no model.zip")
        shutil.copy2(seed_dir / "model.zip", final)
        shutil.copy2(
            seed_dir / "model.vecnormalize.json", seed_dir / "model_final.vecnormalize.json"
        )
    ckpts = sorted((seed_dir / "checkpoints").glob("*_steps.zip"), key=checkpoint_steps)
    if not ckpts:
        raise FileNotFoundError(f"{seed_dir}/checkpoints holds no *_steps.zip to select from")
    stats = json.loads((seed_dir / "train_stats.json").read_text())
    tiers = selection_tiers(seed_dir, tier)
    candidates = []
    for path, steps in [*((c, checkpoint_steps(c)) for c in ckpts), (final, stats["timesteps"])]:
        # the residual applied on every selection tier, n8 too, as when the shipped seeds were
        # selected (the rule was fixed before their scores were seen; it ranks generalisation)
        rows = [
            cell(t, pol, episodes, horizon, out, extrapolate=True)
            for t in tiers
            for pol in (*REFERENCES, str(path))
        ]
        gaps = {g["tier"]: g["gap_closed"] for g in gap_closed(rows)}
        candidates.append(
            {"file": path.name, "steps": steps, "gap_closed": gaps,
             "score": float(np.mean(list(gaps.values())))}
        )  # fmt: skip
        per_tier = " ".join(f"{v:5.2f}" for v in gaps.values())
        print(
            f"{seed_dir.name} {path.name:28s} {steps:>10d} steps  mean gap closed "
            f"{candidates[-1]['score']:6.3f}  {per_tier}"
        )
    best = max(candidates, key=lambda c: c["score"])
    src = seed_dir / "checkpoints" / best["file"] if best["file"] != final.name else final
    if src == final:
        norm = seed_dir / "model_final.vecnormalize.json"
    else:
        norm = companion_file(src, TrainConfig.load(seed_dir / "config.json").algo, "vecnormalize")
        if norm is None or norm.suffix != ".json":
            raise FileNotFoundError(f"{src} has no vecnormalize .json beside it")
    shutil.copy2(src, seed_dir / "model.zip")
    shutil.copy2(norm, seed_dir / "model.vecnormalize.json")
    record = {
        "rule": "highest mean gap closed (IQM held IAE) over the selection tiers",
        "tiers": list(tiers),
        "episodes": episodes,
        "horizon": horizon,
        "seed_base": VALIDATION_SEED_BASE,
        "candidates": candidates,
        "chosen": best["file"],
        "chosen_steps": best["steps"],
    }
    (seed_dir / "selection.json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"{seed_dir}: model.zip is now {best['file']} ({best['steps']} steps)")
    return record


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="directory of the cells")
    p.add_argument(
        "--policy", action="append", default=[],
        help="a learned .zip or BenchMARL export directory (repeatable)",
    )  # fmt: skip
    p.add_argument("--tiers", nargs="+", default=list(TIERS), choices=list(TIERS))
    p.add_argument(
        "--tier", default=None, choices=list(TIERS),
        help="--select: select on this tier only (default: the run's own tier for a "
        "specialist, train --tier; else the selection tiers)",
    )  # fmt: skip
    p.add_argument("--episodes", type=int, default=10, help="episodes per tier (default: 10)")
    p.add_argument("--horizon", type=float, default=300.0, help="episode length [s] (300)")
    p.add_argument(
        "--select", type=Path, default=None, metavar="SEED_DIR",
        help="pick SEED_DIR's checkpoint by the validation split (module docstring)",
    )  # fmt: skip
    p.add_argument(
        "--extrapolate", action="store_true",
        help="apply a learned residual also on tiers whose N its training never had (default: "
        "off there, as in the benchmark)",
    )  # fmt: skip
    args = p.parse_args(argv)
    if args.select is not None:
        try:
            select(args.select, Path(args.out), args.episodes, args.horizon, args.tier)
        except (FileNotFoundError, KeyError, ValueError) as exc:
            print(f"validate: {exc}", file=sys.stderr)
            return 2
        return 0
    for pol in args.policy:
        if not (Path(pol).is_file() or is_benchmarl_policy(pol)):
            print(f"validate: no policy file or BenchMARL export {pol!r}", file=sys.stderr)
            return 2
    out = Path(args.out)
    rows = []
    for tier in args.tiers:
        for pol in (*REFERENCES, *args.policy):
            r = cell(tier, pol, args.episodes, args.horizon, out, args.extrapolate)
            rows.append(r)
            iae, ex = r["summary"]["iae_held_total"], r["summary"]["funnel_exit_steps_held"]
            print(
                f"{tier:12s} {r['policy'][:60]:60s} IQM held IAE {iae['iqm']:9.1f}  "
                f"exits {ex['mean']:9.0f}  ({r['wall_s']:.0f} s)"
                + (" residual off: N outside its training sizes" if r.get("residual_off") else ""),
                flush=True,
            )
    print("\ngap closed (IQM held IAE), exits RL / guarded:")
    for g in gap_closed(rows):
        print(
            f"{g['tier']:12s} {g['policy'][:60]:60s} {g['gap_closed']:6.2f}  "
            f"{g['exits_held']:9.0f} / {g['reference_exits_held']:.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
