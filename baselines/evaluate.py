"""The ``evaluate`` command: score a policy and write its results.

    python -m baselines.evaluate --policy reference --scenario paper --episodes 10 --seed 0 \\
        --out runs/eval

Policies: ``reference`` (PPC + RSIOP, zero residual), ``ppc-delayed``, ``ppc-oracle``,
``backstepping`` (backstepping + delayed samples, the paper's comparison) and the other names
of :data:`baselines.config.CONTROLLERS`, a path to an SB3 ``.zip`` (PPO or SAC), or an RLlib
checkpoint directory of :mod:`baselines.rllib_ppo`; learned policies act as the residual of the
reference they were trained on. The episodes are run by :func:`baselines.scoring.evaluate` (all
in one batched core, ``--backend local``) or one Ray task each (``--backend ray``,
:mod:`baselines.ray_backend`). Writes ``results.json``, ``results.csv`` and one plot per
episode.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env import atomic
from auv_formation_env.cli import add_controller_flags, nonnegative_int

from .config import CONTROLLERS
from .policy_io import PICKLE_WARNING, add_policy_flags, policy_config_path
from .ray_backend import evaluator
from .scoring import is_python_controller
from .stats import flat_metrics

__all__ = ["write_results", "build_parser", "result_key", "main"]


#: The files ``evaluate`` writes (patterns; older sets without a manifest are cleaned by them).
LEGACY_FILES = ("results.json", "results.csv", "episode_*.png")


def write_results(
    res: dict[str, Any],
    out: str | Path,
    plots: bool = True,
    output_set: atomic.OutputSet | None = None,
) -> None:
    """``results.json``, ``results.csv`` and one PNG of true errors per episode, as one output
    set (:class:`~auv_formation_env.atomic.OutputSet`; with ``output_set`` the caller commits
    it)."""
    own = output_set is None
    oset = atomic.OutputSet(out, "evaluate", LEGACY_FILES) if own else output_set
    try:
        _write_results(res, oset.staging, plots)
        if own:
            oset.commit()
    finally:
        if own and not oset.committed:
            oset.abort()


def _write_results(res: dict[str, Any], out: Path, plots: bool) -> None:
    doc = {k: v for k, v in res.items() if k not in ("traces", "funnel")}
    atomic.write_text(out / "results.json", json.dumps(doc, indent=1, allow_nan=False))
    rows = [
        {"episode": k, "seed": r["seed"], **flat_metrics(r)} for k, r in enumerate(res["episodes"])
    ]
    atomic.write_csv(out / "results.csv", list(rows[0]), [list(r.values()) for r in rows])
    if plots and "traces" in res:
        from auv_formation_env.plotting import new_figure

        tr, fu = res["traces"], res["funnel"]
        t = (np.arange(tr.shape[0]) + 1) * res["dt"]
        for k in range(tr.shape[1]):
            fig = new_figure((12, 3.2))
            axes = fig.subplots(1, 3, sharex=True)
            for c, ax in enumerate(axes):
                for i in range(tr.shape[2]):
                    ax.plot(t, tr[:, k, i, c], lw=0.9, label=f"AUV{i + 1}")
                ax.plot(t, fu[:, k, 0, c, 0], "r:", lw=0.8)
                ax.plot(t, -fu[:, k, 0, c, 1], "r:", lw=0.8)
                ax.set_title(f"{'xyz'[c]} error [m]", fontsize=9)
                ax.set_xlabel("t [s]")
            axes[0].legend(fontsize=7)
            fig.suptitle(f"{res['policy']}: episode {k} (seed {res['episodes'][k]['seed']})")
            fig.tight_layout()
            atomic.save_figure(fig, out / f"episode_{k:03d}.png", dpi=90)


def build_parser(prog: str = "evaluate") -> argparse.ArgumentParser:
    from auv_formation_env.cli import HelpFormatter

    p = argparse.ArgumentParser(
        prog=prog,
        description="Evaluate a policy: K episodes in one batched core, scored by the "
        "closed-loop runner's metrics (results.json, results.csv, one plot per episode).",
        epilog=PICKLE_WARNING
        + "\n\nexample:\n  "
        + prog
        + " --policy ppc-guarded --scenario paper --episodes 10 "
        "--seed 0 --out runs/eval",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--policy",
        required=True,
        help=f"a reference controller ({', '.join(sorted(CONTROLLERS))}), an SB3 model .zip, "
        "an RLlib checkpoint directory, or a Python controller package.module:Class "
        "(docs/controllers.md; imported from the current folder or the installed packages: "
        "importing it runs its code, name only code you trust)",
    )
    add_controller_flags(p)
    p.add_argument(
        "--scenario",
        default="paper",
        help="paper, randomized (the training distribution) or a scenario TOML file "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--episodes", type=int, default=10, help="number of episodes (default: %(default)s)"
    )
    p.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of the first episode; episode k gets seed + k (default: %(default)s)",
    )
    p.add_argument(
        "--horizon", type=float, default=None, help="episode length [s] (default: the scenario's)"
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output directory (results.json, results.csv, episode_*.png)",
    )
    p.add_argument(
        "--no-plots", action="store_true", help="skip the per-episode plots (default: drawn)"
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: one batched core; ray: one Ray task per episode (the distributed extra) "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address, e.g. ray://HEAD:10001 (backend ray; default: start Ray locally)",
    )
    add_policy_flags(p)
    return p


def result_key(args: argparse.Namespace) -> dict[str, Any]:
    """Everything an ``evaluate`` run's results depend on (:mod:`baselines.digest`): the
    policy (its file and training config by digest), the scenario's content, the episodes,
    seed, horizon, the plots asked for, the backend and the code."""
    from .digest import code_digest, policy_digest, scenario_digest

    policy = str(args.policy)
    if is_python_controller(policy):
        from .digest import controller_digest

        pol = {**controller_digest(policy, args.controller_args), "oracle": args.oracle_view}
    else:
        config = None if policy in CONTROLLERS else policy_config_path(policy)
        pol = policy_digest(policy, config)
    return {
        "policy": pol,
        "scenario": {"name": str(args.scenario), "sha256": scenario_digest(args.scenario)},
        "episodes": args.episodes,
        "seed": args.seed,
        "horizon": args.horizon,
        "plots": not args.no_plots,
        "backend": args.backend,
        "accept_default_settings": args.accept_default_settings,
        "extrapolate": args.extrapolate,
        "code": code_digest(),
    }


def main(argv=None, prog: str = "evaluate") -> int:
    args = build_parser(prog).parse_args(argv)
    done = args.out / "results.json"
    key = result_key(args)
    manifest = atomic.read_manifest(args.out, verify=True)
    if manifest is not None and manifest.get("command") == "evaluate" and done.exists():
        try:
            if json.loads(done.read_text()).get("key") == key:
                print(f"{done} is complete for these arguments; nothing to do")
                return 0
        except (OSError, ValueError, AttributeError):
            pass
    oset = atomic.OutputSet(args.out, "evaluate", LEGACY_FILES)  # --out writable: checked now
    try:
        return _run_main(args, key, oset)
    finally:
        if not oset.committed:
            oset.abort()


def _run_main(args: argparse.Namespace, key: dict[str, Any], oset: atomic.OutputSet) -> int:
    trust = dict(
        allow_pickle=args.allow_pickle,
        accept_default_settings=args.accept_default_settings,
        extrapolate=args.extrapolate,
    )
    scenario, spec = args.scenario, None
    if scenario == "randomized":
        from .train import train_distribution

        scenario, spec = "paper", train_distribution()
    if is_python_controller(args.policy):
        if args.backend != "local":
            raise SystemExit(
                f"evaluate: error: a Python controller ({args.policy}) runs on the local backend "
                "only (its module is imported from this process's folder)"
            )
        trust = dict(controller_args=args.controller_args, oracle_view=args.oracle_view)
    elif args.controller_args is not None or args.oracle_view:
        raise SystemExit(
            "evaluate: error: --controller-args and --oracle-view are for a Python controller "
            "(--policy package.module:Class)"
        )
    run = evaluator(args.backend, args.address)
    res = run(
        args.policy, scenario, args.episodes, args.seed, horizon=args.horizon, randomize=spec,
        record=not args.no_plots, **trust,
    )  # fmt: skip
    res["key"] = key
    if res.get("residual_off"):
        print(f"evaluate: note: {res['residual_off']}")
    write_results(res, args.out, plots=not args.no_plots, output_set=oset)
    oset.commit()
    s = res["summary"]
    print(
        f"{args.policy}: IAE total {s['iae_total']['mean']:.1f} "
        f"+- {s['iae_total']['ci95']:.1f} m s (held {s['iae_held_total']['mean']:.1f}), "
        f"funnel exits {s['funnel_exit_steps']['mean']:.0f}, "
        f"diverged {s['diverged']['mean']:.0%}, return {s['mean_return']['mean']:.1f} "
        f"-> {args.out}/results.json"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
