"""Stability check of the benchmark: does a rounding-level change move its aggregates?

Runs the suite twice: as it is, and with every tier's initial positions shifted by ``--delta``
(default 1e-12 m, about 1e-13 of the positions: a change at the level of the kernel's rounding).
For every tier, policy and aggregate (IQM and mean of the held IAE, success rate) it prints how
far the aggregate moved against the half-width of its 95 % interval, and exits 1 when any moved
by more (a tier that cannot meet this measures chaos, not control, and is to be redesigned).

Run: ``python benchmarks/stability.py --out runs/stability [--suite standard] [--episodes N]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

#: Relative tolerance that stands for the half-width of a zero-width interval.
ZERO_WIDTH_REL = 1e-6


def _perturbed(delta: float):
    from baselines.benchmark import Tier

    original = Tier.scenario

    def scenario(self):
        sc = original(self)
        eta = np.asarray(sc.eta0, dtype=float).copy()
        eta[:, :3] += delta
        return sc.replace(eta0=tuple(map(tuple, eta.tolist())))

    return original, scenario


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="directory for the two runs")
    p.add_argument("--suite", default="standard", help="benchmark suite (default standard)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per tier (suite's)")
    p.add_argument("--delta", type=float, default=1e-12, help="initial position shift [m]")
    p.add_argument("--policy", action="append", default=None, help="policies (default: suite's)")
    args = p.parse_args()
    from baselines import benchmark

    t0 = time.perf_counter()
    kw = dict(episodes=args.episodes, policies=args.policy)
    base = benchmark.run_benchmark(args.suite, out=args.out / "base", **kw)
    original, shifted = _perturbed(args.delta)
    benchmark.Tier.scenario = shifted
    try:
        moved = benchmark.run_benchmark(args.suite, out=args.out / "shifted", **kw)
    finally:
        benchmark.Tier.scenario = original
    print(
        f"\nstability check: initial positions + {args.delta:g} m "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    print(
        f"{'tier':12s} {'policy':34s} {'aggregate':18s} {'base':>10s} {'shifted':>10s} "
        f"{'moved/half-width':>17s}"
    )
    worst, bad = 0.0, 0
    for a, b in zip(base, moved, strict=True):
        for metric, agg in (
            ("iae_held_total", "iqm"),
            ("iae_held_total", "mean"),
            ("success", "mean"),
        ):
            sa, sb = a["summary"][metric], b["summary"][metric]
            lo, hi = sa[f"{agg}_ci95"]
            half = 0.5 * (hi - lo)
            d = abs(sb[agg] - sa[agg])
            if half == 0.0:
                # a tier whose episodes are all alike (a zero-width interval): a move within
                # ZERO_WIDTH_REL of the value is rounding, not chaos
                half = ZERO_WIDTH_REL * max(abs(sa[agg]), 1e-300)
            ratio = d / half
            worst = max(worst, ratio)
            bad += ratio >= 1.0
            flag = "  MOVED" if ratio >= 1.0 else ""
            print(
                f"{a['tier']:12s} {a['policy']:34s} {agg + ' ' + metric[:8]:18s} "
                f"{sa[agg]:10.3f} {sb[agg]:10.3f} {ratio:17.3f}{flag}"
            )
    print(f"largest move: {worst:.3f} of the half-width; {bad} aggregate(s) moved by more")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
