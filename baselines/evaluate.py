"""Score any policy through the same env and the same metrics as the closed-loop runner.

    python -m baselines.evaluate --policy reference --scenario paper --episodes 10 --seed 0 \\
        --out runs/eval

Policies: ``reference`` (PPC + RSIOP, zero residual), ``ppc-delayed``, ``ppc-oracle``,
``backstepping`` (backstepping + delayed samples, the paper's comparison), a path to an SB3
``.zip`` (PPO or SAC), or an RLlib checkpoint directory of :mod:`baselines.rllib_ppo`; learned
policies act as the residual of PPC + RSIOP. All episodes of a call run in one
batched core (one formation each), seeded ``seed, seed + 1, ...``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env import atomic
from auv_formation_env.cli import nonnegative_int
from auv_formation_env.env_core import FormationCore, RandomizeSpec
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.runner import held_exit_steps, held_metrics, summarize

from .config import CONTROLLERS, REFERENCES, TrainConfig, controller_config
from .policy_io import (
    PICKLE_WARNING,
    add_policy_flags,
    check_policy_spaces,
    env_settings,
    load_policy,
    policy_config_path,
    policy_env_settings,
)
from .stats import flat_metrics, summarize_episodes

__all__ = [
    "evaluate",
    "held_exit_steps",
    "main",
]


@contextmanager
def policy_threads(model: Any) -> Iterator[None]:
    """Run the body with torch on one thread when ``model`` is a learned policy, restoring
    torch's thread count afterwards. The policies are small MLPs evaluated on one batch per
    control step: torch's parallel regions cost more than they give there, and when the other
    core is busy they wait for a descheduled thread (measured on the ``n8`` tier, 50 episodes of
    30 s beside a loaded machine: 34 s of torch time on 2 threads, 0.2 s on one)."""
    if model is None:
        yield
        return
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def evaluate(
    policy: str,
    scenario: Any = "paper",
    episodes: int = 10,
    seed: int = 0,
    horizon: float | None = None,
    randomize: RandomizeSpec | None = None,
    record: bool = True,
    residual_authority: float | None = None,
    control_period: float | None = None,
    allow_pickle: bool = False,
    accept_default_settings: bool = False,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy`` and return per-episode metrics and a summary.

    A learned policy acts with the residual authority and control period it was trained with
    (:func:`baselines.policy_io.policy_env_settings`; a policy without its ``config.json`` is
    refused unless ``accept_default_settings``) unless ``residual_authority`` /
    ``control_period`` [s] are given; a reference controller runs at ``control_period``
    (default 0.1 s), where it matters only for the recorded traces and the per-period return.
    Policy files are loaded without unpickling unless ``allow_pickle``
    (:func:`baselines.policy_io.load_policy`).

    A diverged formation is frozen, so its IAE stops growing there. Each episode therefore
    also has ``iae_held``: the IAE to the horizon with the last finite true error of each AUV
    held from the divergence on (equal to ``iae`` when nothing diverged), so that diverging
    early does not score better than staying in formation badly; likewise
    ``funnel_exit_steps_held`` adds the remaining AUV-steps in which that held error is outside
    the still-shrinking funnel (:func:`auv_formation_env.runner.held_exit_steps`).

    Returns:
        ``{"policy", "episodes": [metrics + iae_held + mean_return + cost + diverged],
        "summary": {key: {"mean", "ci95"}}, "traces": (T, K, N, 3) true errors,
        "funnel": (T, K, N, 3, 2)}``.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    model = None
    slots = None
    settings = env_settings(TrainConfig())  # the training defaults
    if policy in CONTROLLERS:
        ck, ek = CONTROLLERS[policy].controller, CONTROLLERS[policy].estimator
        mode = "reference"
    else:
        explicit = residual_authority is not None and control_period is not None
        settings = policy_env_settings(policy, accept_defaults=accept_default_settings or explicit)
        model = load_policy(policy, allow_pickle=allow_pickle)
        ck = REFERENCES[settings["reference"]]
        ek = "rsiop"
        mode = "residual"
        # the policy's observation fixes the number of neighbour slots (24 + 8 K entries)
        slots = check_policy_spaces(model, str(policy))
        if hasattr(model, "n_auv"):
            model.n_auv = None  # set below, once the formation size is known
    core = FormationCore(
        scenario=scenario,
        num_envs=episodes,
        action_mode=mode,
        controller=controller_config(ck),
        estimator=EstimatorConfig(kind=ek),
        randomize=randomize,
        horizon=horizon,
        residual_authority=(
            settings["residual_authority"] if residual_authority is None else residual_authority
        ),
        control_period=settings["control_period"] if control_period is None else control_period,
        max_neighbours=slots,
    )
    b, n = core.num_envs, core.n_auv
    if record:  # traces (3) and funnel (6) floats per AUV, formation and control step
        from auv_formation_env.runner import MEMORY_FRACTION, MemoryBudgetError, available_memory

        need, avail = 8 * 9 * b * n * core.max_steps, available_memory()
        if avail is not None and need > MEMORY_FRACTION * avail:
            raise MemoryBudgetError(
                f"the traces of {b} episode(s) of {core.max_steps} control steps of {n} AUVs "
                f"would need {need / 2**30:,.1f} GiB but {avail / 2**30:,.1f} GiB is available "
                f"(traces may use {MEMORY_FRACTION:.0%}); evaluate without them (record=False, "
                "--no-plots), with fewer episodes or a shorter horizon"
            )
    obs = core.reset(seeds=[seed + k for k in range(episodes)])
    if model is not None and hasattr(model, "n_auv"):
        model.n_auv = n
    returns = np.zeros(b)
    cost = np.zeros(b)
    alive = np.ones(b, dtype=bool)
    last_err = np.zeros((b, n, 3))  # last finite true error of each formation [m]
    zero = np.zeros((b, n, 3))
    traces, funnel = [], []
    with policy_threads(model):
        for _ in range(core.max_steps):
            if model is None:
                act = zero
            else:
                act, _ = model.predict(obs.reshape(b * n, -1), deterministic=True)
                act = np.asarray(act, dtype=np.float64).reshape(b, n, 3)
            r = core.step(act)
            obs = r.obs
            returns += np.where(alive, r.reward.mean(axis=1), 0.0)
            cost += np.where(alive, r.info["cost"].sum(axis=1), 0.0)
            err = r.info["true_error"]
            fin = alive & np.isfinite(err).all(axis=(1, 2))
            last_err[fin] = err[fin]
            alive &= ~r.terminated
            if record:
                traces.append(err.copy())
                funnel.append(np.stack([r.info["funnel_upper"], r.info["funnel_lower"]], axis=-1))
    rows = []
    horizon_s = core.max_steps * core.control_period
    for k in range(b):
        m = summarize(core.sim, k)
        if m.get("nonfinite_metrics"):
            raise ValueError(
                f"episode {k} (seed {seed + k}) has non-finite metrics "
                f"({', '.join(m['nonfinite_metrics'])}) from finite inputs: the scenario's "
                "values overflow them (a huge offset or leader term?); evaluate scores episodes "
                "whose metrics are finite"
            )
        m["mean_return"] = float(returns[k])
        m["cost"] = float(cost[k])
        m["diverged"] = bool(core.sim.status[k] >= 0)
        m.update(held_metrics(core.sim, k, m, last_err[k], horizon_s))
        m["seed"] = seed + k
        rows.append(m)
    out = {
        "policy": str(policy),
        "controller": ck,
        "estimator": ek,
        "residual_authority": core.residual_authority,
        "control_period": core.control_period,
        "episodes": rows,
        "summary": summarize_episodes(rows),
    }
    if record:
        out["traces"] = np.stack(traces)
        out["funnel"] = np.stack(funnel)
        out["dt"] = core.control_period
    return out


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
        help=f"a reference controller ({', '.join(sorted(CONTROLLERS))}), an SB3 model .zip "
        "or an RLlib checkpoint directory",
    )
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
    config = None if policy in CONTROLLERS else policy_config_path(policy)
    return {
        "policy": policy_digest(policy, config),
        "scenario": {"name": str(args.scenario), "sha256": scenario_digest(args.scenario)},
        "episodes": args.episodes,
        "seed": args.seed,
        "horizon": args.horizon,
        "plots": not args.no_plots,
        "backend": args.backend,
        "accept_default_settings": args.accept_default_settings,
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
        allow_pickle=args.allow_pickle, accept_default_settings=args.accept_default_settings
    )
    scenario, spec = args.scenario, None
    if scenario == "randomized":
        from .train import train_distribution

        scenario, spec = "paper", train_distribution()
    if args.backend == "ray":
        from .ray_backend import evaluate_ray

        res = evaluate_ray(
            args.policy, scenario, args.episodes, args.seed, args.horizon, spec,
            record=not args.no_plots, address=args.address, **trust,
        )  # fmt: skip
    else:
        res = evaluate(
            args.policy, scenario, args.episodes, args.seed, horizon=args.horizon, randomize=spec,
            record=not args.no_plots, **trust,
        )  # fmt: skip
    res["key"] = key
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
