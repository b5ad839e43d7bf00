"""Speed of a 64-episode evaluation sweep: local (one batched core) versus Ray tasks.

    python -m baselines.ray_sweep_bench [--episodes 64] [--horizon 60]

Prints Ray's start-up cost apart from the sweep itself.
"""

from __future__ import annotations

import argparse
import time

from .scoring import evaluate
from .train import train_distribution


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--horizon", type=float, default=60.0)
    p.add_argument("--num-cpus", type=int, default=2)
    args = p.parse_args(argv)
    spec = train_distribution()
    kw = dict(episodes=args.episodes, seed=0, horizon=args.horizon, randomize=spec, record=False)
    evaluate("reference", "paper", **{**kw, "episodes": 1, "horizon": 1.0})  # compile/warm
    t0 = time.perf_counter()
    local = evaluate("reference", "paper", **kw)
    t_local = time.perf_counter() - t0
    import ray

    from .ray_backend import evaluate_ray

    t0 = time.perf_counter()
    ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    evaluate_ray("reference", "paper", **{**kw, "episodes": args.num_cpus, "horizon": 1.0})
    t_start = time.perf_counter() - t0
    print(
        f"{args.episodes} episodes x {args.horizon:g} s, PPC+RSIOP, randomised: local batched "
        f"{t_local:.2f} s; Ray start-up (init + first tasks) {t_start:.2f} s"
    )
    for per in (1, args.episodes // args.num_cpus):
        t0 = time.perf_counter()
        remote = evaluate_ray("reference", "paper", episodes_per_task=per, **kw)
        t_ray = time.perf_counter() - t0
        diff = [
            k
            for k, (a, b) in enumerate(zip(local["episodes"], remote["episodes"], strict=True))
            if a != b
        ]
        print(
            f"  Ray, {per} episode(s) per task, {args.num_cpus} workers: {t_ray:.2f} s "
            f"(speed-up {t_local / t_ray:.2f}x); episodes differing from local: {diff}"
        )
    ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
