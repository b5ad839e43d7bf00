"""Random and reference-controller rollouts through the PettingZoo Parallel API.

    python examples/pettingzoo_rollout.py --policy reference --horizon 60
    python examples/pettingzoo_rollout.py --policy random --randomize

``reference`` sends zero residuals (the paper's PPC + RSIOP acts alone); ``random`` sends
uniform residuals in [-1, 1]^3 (scaled by the residual authority, 20 % of each limit).
"""

from __future__ import annotations

import argparse

import numpy as np

import auv_formation_env as afe


def rollout(policy: str, horizon: float, seed: int, randomize: bool) -> dict:
    env = afe.parallel_env(horizon=horizon, randomize=randomize or None)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    returns = {a: 0.0 for a in env.agents}
    costs = {a: 0.0 for a in env.agents}
    steps = 0
    while env.agents:
        if policy == "random":
            actions = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        else:
            actions = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
        obs, rewards, term, trunc, infos = env.step(actions)
        for a, r in rewards.items():
            returns[a] += r
            costs[a] += infos[a]["cost"]
        steps += 1
    env.close()
    return {"steps": steps, "returns": returns, "funnel_exit_steps": costs}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", choices=("random", "reference"), default="reference")
    p.add_argument("--horizon", type=float, default=60.0, help="episode length [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", action="store_true", help="domain randomisation")
    args = p.parse_args(argv)
    out = rollout(args.policy, args.horizon, args.seed, args.randomize)
    print(f"{args.policy}: {out['steps']} steps")
    for a in out["returns"]:
        print(
            f"  {a}: return {out['returns'][a]:9.2f}, "
            f"steps outside the funnel {out['funnel_exit_steps'][a]:.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
