"""Ablation of the guarded reference's mechanisms (controllers.Guards) on every benchmark tier.

For each tier (the standard suite's scenarios and test seeds) and each variant (the paper's PPC,
each guard alone, all guards), runs PPC + RSIOP with that variant and prints a markdown table of
the diverged episodes, the mean and IQM held IAE [m s], the fraction of AUV-time inside the
funnel, the success rate and the funnel recoveries per episode.

Run: ``python benchmarks/guard_ablation.py [--episodes 20] [--horizon 300] [--variants NAME ...]``
(``--variants``: a subset of the variants, e.g. ``"all guards (default)" "all guards + start-up
hold"``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

VARIANTS = {
    "paper (no guards)": None,
    "pitch envelope only": dict(recovery=False, antiwindup=False),
    "funnel recovery only": dict(theta_max=None, antiwindup=False),
    "anti-windup only": dict(theta_max=None, recovery=False),
    "all guards (default)": {},
}
#: Variants of the whole controller beside the guards (``ControllerConfig.guarded(**kw)``).
CONTROLLER_VARIANTS = {
    "all guards + start-up hold": dict(startup="hold"),
}


def run_tier(tier, ctl, episodes: int, horizon: float, estimator: str = "rsiop") -> dict:
    from auv_formation_env.env_core import FormationCore
    from auv_formation_env.estimators import EstimatorConfig
    from auv_formation_env.runner import summarize
    from baselines.config import TEST_SEED_BASE
    from baselines.stats import iqm

    core = FormationCore(
        scenario=tier.scenario(),
        num_envs=episodes,
        action_mode="reference",
        controller=ctl,
        estimator=EstimatorConfig(kind=estimator),
        randomize=tier.randomize,
        horizon=horizon,
    )
    core.reset(seeds=[TEST_SEED_BASE + k for k in range(episodes)])
    sim = core.sim
    total = int(round(horizon / sim.dt))
    done = 0
    while done < total and np.any(sim.status < 0):
        m = min(1000, total - done)
        sim.advance(m)
        done += m
    ms = [summarize(sim, b) for b in range(episodes)]
    iae = np.array([sum(m["iae"].values()) for m in ms])
    div = sim.status >= 0
    # held IAE: a diverged formation's last true error held to the horizon
    rest = np.where(div, horizon - sim.status * sim.dt, 0.0)
    held = iae + rest * np.abs(sim.o_err).sum(axis=(1, 2))
    return {
        "diverged": int(div.sum()),
        "held_mean": float(held.mean()),
        "held_iqm": iqm(held),
        "inside": float(np.mean([m["inside_funnel_fraction"] for m in ms])),
        "success": float(np.mean([m["success"] for m in ms])),
        "recoveries": float(np.mean([m["funnel_recoveries"] for m in ms])),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20, help="test episodes per tier")
    p.add_argument("--horizon", type=float, default=300.0, help="episode length [s]")
    p.add_argument("--tiers", default=None, help="comma-separated tiers (default: all)")
    p.add_argument(
        "--variants",
        nargs="*",
        default=None,
        help=f"variants (default: all): {', '.join([*VARIANTS, *CONTROLLER_VARIANTS])}",
    )
    args = p.parse_args()
    from auv_formation_env.controllers import ControllerConfig, Guards
    from baselines.benchmark import TIERS

    names = args.tiers.split(",") if args.tiers else list(TIERS)
    t0 = time.perf_counter()
    print(f"{args.episodes} episodes per tier, {args.horizon:g} s, PPC + RSIOP\n")
    print(
        "| tier | variant | diverged | IAE held mean | IAE held IQM | inside | success "
        "| recoveries |"
    )
    print("|---|---|---|---|---|---|---|---|")
    variants = {
        label: ControllerConfig() if kw is None else ControllerConfig.guarded(guards=Guards(**kw))
        for label, kw in VARIANTS.items()
    }
    variants.update(
        {label: ControllerConfig.guarded(**kw) for label, kw in CONTROLLER_VARIANTS.items()}
    )
    if args.variants:
        unknown = sorted(set(args.variants) - set(variants))
        if unknown:
            p.error(f"unknown variants {unknown}; choose from {list(variants)}")
        variants = {k: v for k, v in variants.items() if k in args.variants}
    for name in names:
        for label, ctl in variants.items():
            r = run_tier(TIERS[name], ctl, args.episodes, args.horizon)
            print(
                f"| {name} | {label} | {r['diverged']}/{args.episodes} | {r['held_mean']:.1f} "
                f"| {r['held_iqm']:.1f} | {r['inside']:.3f} | {r['success']:.2f} "
                f"| {r['recoveries']:.1f} |",
                flush=True,
            )
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
