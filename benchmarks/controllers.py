"""How long a tier takes with a Python controller, against a learned policy and the compiled
reference. Prints its figures (docs/controllers.md, "Speed").

    python benchmarks/controllers.py [--busy] [--episodes 50] [--horizon 300]

Each row is one :func:`baselines.scoring.evaluate` of the ``paper`` scenario with ``episodes``
formations in one batch (no traces), wall time of the call:

- the numpy PPC example (``examples/controllers/numpy_ppc.py``) called every 0.01 s (the
  scenario's ``dt``, as the compiled PPC) and every 0.1 s;
- the shipped learned residual policy (``baselines/policies/ppo_guarded_iae/seed_0``), every
  0.1 s, one torch thread;
- the compiled guarded reference (no Python in the loop).

``--busy`` runs a busy loop in another process beside the timed parts. The rows run one after
the other, interleaved over ``--repeat`` rounds; the best wall time of each is printed.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "examples" / "controllers"))
from toolchain import Busy  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--horizon", type=float, default=300.0)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--busy", action="store_true", help="a busy process beside the timed parts")
    args = p.parse_args(argv)
    from numpy_ppc import NumpyPPC

    from baselines.config import SHIPPED_GROUP
    from baselines.scoring import evaluate

    learned = str(SHIPPED_GROUP / "seed_0" / "model.zip")
    rows = {
        "numpy PPC, every 0.01 s": lambda: evaluate(NumpyPPC(), **kw),
        "numpy PPC, every 0.1 s": lambda: evaluate(NumpyPPC(period=0.1), **kw),
        "learned residual (PPO), every 0.1 s": lambda: evaluate(learned, **kw),
        "compiled guarded reference": lambda: evaluate("ppc-guarded", **kw),
    }
    kw = dict(scenario="paper", episodes=args.episodes, horizon=args.horizon, record=False)
    evaluate("ppc-guarded", scenario="paper", episodes=1, horizon=1.0, record=False)  # compile
    best = dict.fromkeys(rows, float("inf"))
    with Busy() if args.busy else contextlib.nullcontext():
        for _ in range(args.repeat):
            for name, fn in rows.items():
                t0 = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t0)
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
        f"{os.getloadavg()[0]:.2f}, busy process: {'yes' if args.busy else 'no'}; "
        f"{args.episodes} episodes of {args.horizon:g} s (paper), best of {args.repeat}"
    )
    for name, wall in best.items():
        print(f"  {name:40s} {wall:8.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
