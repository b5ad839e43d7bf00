"""A custom scenario file: six AUVs in a wedge, acoustic delays with jitter, bursty losses and
stronger currents (``examples/scenarios/wedge6.toml``), run in closed loop and as an env.

    python examples/custom_scenario.py [--horizon 60]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import auv_formation_env as afe
from auv_formation_env.runner import run

HERE = Path(__file__).parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--horizon", type=float, default=60.0)
    args = p.parse_args(argv)
    sc = afe.load(HERE / "scenarios" / "wedge6.toml")
    res = run(sc, horizon=args.horizon)
    m = res.metrics
    print(
        f"{sc.name}: {sc.n_auv} AUVs, IAE (x, y, z) = "
        + ", ".join(f"{m['iae'][a]:.1f}" for a in "xyz")
    )
    for name, link in m["links"].items():
        print(
            f"  link {name}: sent {link['sent']}, lost {link['lost']}, "
            f"mean age {link['mean_age']:.2f} s"
        )
    env = afe.parallel_env(scenario=sc, horizon=args.horizon)
    env.reset(seed=0)
    total = 0.0
    while env.agents:
        _, r, _, _, _ = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
        total += sum(r.values())
    print(f"  env with zero residuals: return summed over agents {total:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
