"""The engine's start-up and per-step costs, as a user meets them. Prints its figures.

    python benchmarks/engine.py [--busy] [--repeat 5]

- **cold compile**: ``auv-formation compile`` in a fresh process with an empty cache
  directory (``XDG_CACHE_HOME`` set to a new temporary directory), wall time;
- **warm start**: a fresh process, caches filled: ``import auv_formation_env`` and the first
  ``parallel_env().reset()``, wall time inside the process;
- **ParallelEnv.step breakdown** (paper, zero residual, one formation): calls/s, and per step
  the kernel's arithmetic (the driver's call minus the same call with nothing to step), the
  call's dispatch (argument unboxing), and everything else (the adapter, checks, infos).

``--busy`` runs a busy loop in another process beside the timed parts (not the compile).
For ns per agent-step side by side with another tree, use ``benchmarks/carve_gate.py gate``;
for the vector envs and fork-based toolchains, ``benchmarks/toolchain.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toolchain import Busy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

_WARM = """
import time
t0 = time.perf_counter()
import auv_formation_env as afe
env = afe.parallel_env(scenario="paper")
env.reset(seed=0)
print(time.perf_counter() - t0)
"""


def cold_compile() -> tuple[float, str]:
    """Seconds of ``auv-formation compile`` with an empty cache, and what it printed."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env["XDG_CACHE_HOME"] = tmp
        cmd = [sys.executable, "-m", "auv_formation_env.cli", "compile"]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT, timeout=3600)
        dt = time.perf_counter() - t0
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        return dt, (p.stdout + p.stderr).strip()


def warm_start(repeat: int) -> float:
    """Best wall time [s] of import + first ``parallel_env().reset()`` in a fresh process."""
    best = float("inf")
    for _ in range(repeat):
        p = subprocess.run(
            [sys.executable, "-c", _WARM], capture_output=True, text=True, cwd=ROOT, timeout=600
        )
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        best = min(best, float(p.stdout.strip().splitlines()[-1]))
    return best


def step_breakdown(seconds: float, repeat: int) -> dict[str, float]:
    """``ParallelEnv.step`` calls/s and where a step's time goes [us]."""
    import auv_formation_env as afe
    from auv_formation_env import core, kernel, threads

    env = afe.parallel_env(scenario="paper")
    env.reset(seed=0)
    zero = {a: np.zeros(3, np.float32) for a in env.agents}
    inside = []
    real = threads.call_kernel

    def timed(driver, args, n_b, batch):
        t0 = time.perf_counter()
        real(driver, args, n_b, batch)
        inside.append(time.perf_counter() - t0)

    core.call_kernel = timed
    try:
        best_rate, best_inside = 0.0, float("inf")
        for _ in range(repeat):
            inside.clear()
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                if not env.agents:
                    env.reset(seed=n)
                env.step(zero)
                n += 1
            rate = n / (time.perf_counter() - t0)
            if rate > best_rate:
                best_rate, best_inside = rate, float(np.median(inside))
    finally:
        core.call_kernel = real
    # the same driver call with nothing to step: dispatch and unboxing
    sim = env.core.sim
    dispatch = float("nan")
    if sim is not None and sim._body is not None:
        run = kernel._run_group(
            step_index=sim.step_index,
            active=np.zeros(sim.n_b, np.bool_),
            n_iter=1,
            prepare=False,
            dt=sim.dt,
            mode=0,
            rec_every=1,
        )
        reps = 2000
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            for _ in range(reps):
                kernel._kernel(
                    sim._body,
                    sim._held,
                    sim._held_no_rec,
                    run,
                    np.zeros(1, np.int64),
                    sim.n_b,
                    sim.n_b,
                )
            best = min(best, (time.perf_counter() - t0) / reps)
        dispatch = best
    step = 1.0 / best_rate
    arithmetic = best_inside - dispatch
    return {
        "calls_per_s": best_rate,
        "step_us": step * 1e6,
        "arithmetic_us": arithmetic * 1e6,
        "dispatch_us": dispatch * 1e6,
        "rest_us": (step - arithmetic - dispatch) * 1e6,
        "outside_share": (step - arithmetic) / step,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--busy", action="store_true", help="a busy process beside the timed parts")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--skip-compile", action="store_true")
    args = ap.parse_args(argv)
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", flush=True)
    if not args.skip_compile:
        dt, out = cold_compile()
        print(f"cold compile (auv-formation compile, empty cache): {dt:.1f} s", flush=True)
        for line in out.splitlines():
            print(f"    {line}")
    with Busy() if args.busy else contextlib.nullcontext():
        label = "beside a busy process" if args.busy else "idle"
        print(f"warm start ({label}): {warm_start(args.repeat):.2f} s", flush=True)
        b = step_breakdown(args.seconds, args.repeat)
        print(
            f"ParallelEnv.step ({label}): {b['calls_per_s']:,.0f} calls/s = {b['step_us']:.0f} us"
            f" per step: kernel arithmetic {b['arithmetic_us']:.0f} us, dispatch"
            f" {b['dispatch_us']:.0f} us, adapter and the rest {b['rest_us']:.0f} us"
            f" (outside the arithmetic: {100 * b['outside_share']:.0f} %)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
