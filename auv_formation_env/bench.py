"""Throughput benchmark of the closed-loop core (``auv-formation bench``). Prints its figures.

An *agent-step* is one AUV advanced one ``dt`` with its controller and predictor (and its share
of the links). Timings are the best of ``repeat`` runs, compile and first-call times apart.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numba

from . import atomic
from .controllers import ControllerConfig
from .core import Simulation
from .estimators import EstimatorConfig
from .scenario import generate, paper

__all__ = ["run_benchmark"]


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run_benchmark(quick: bool = False, repeat: int = 3, out: Path | None = None) -> dict:
    """Measure and print: first call, a 300 s paper run, batched throughput, N scaling.
    ``out`` (a JSON file) is checked before anything runs: ``ValueError`` when it could not be
    written there."""
    if out is not None:
        _check_writable(Path(out))
    res: dict = {"threads": numba.get_num_threads(), "cpus": os.cpu_count()}
    sc = paper()
    est = EstimatorConfig(kind="rsiop")
    ctl = ControllerConfig(kind="ppc")
    t0 = time.perf_counter()
    sim = Simulation(sc, controller=ctl, estimator=est)
    sim.advance(1)
    res["first_call_s"] = time.perf_counter() - t0
    print(f"first call (compile, or load of the numba cache): {res['first_call_s']:.2f} s")

    def single():
        sim.reset()
        sim.advance(sc.n_steps)

    res["paper_300s_ppc_rsiop_s"] = _best(single, repeat)
    print(
        f"one 300 s PPC+RSIOP paper run (4 AUVs, dt 0.01, 30000 steps): "
        f"{res['paper_300s_ppc_rsiop_s']:.3f} s of stepping"
    )
    res["batched"] = {}
    for b in (1, 64, 1024):
        bs = Simulation(sc, controller=ctl, estimator=est, batch=b)
        n = max(200, int((60_000 if quick else 400_000) / b))
        bs.advance(10)
        dt_ = _best(lambda bs=bs, n=n: bs.advance(n), repeat)
        rate = b * sc.n_auv * n / dt_
        res["batched"][b] = rate
        print(f"batched B = {b:5d}: {rate / 1e6:6.3f} M agent-steps/s")
    res["scaling"] = {}
    for n_auv in (4, 16, 64):
        # 0.5 s delays: with 2 s delays, chains deeper than ~3 links lose PPC+RSIOP's stability
        # (a vehicle pitches over), which would freeze formations and flatter the timing
        g = generate(n_auv, shape="wedge", graph="tree", delay=0.5, delay_amplitude=0.1)
        b = max(1, 4096 // n_auv)
        bs = Simulation(g, controller=ctl, estimator=est, batch=b)
        steps = 200 if quick else 1000
        bs.advance(10)
        dt_ = _best(lambda bs=bs, steps=steps: bs.advance(steps), repeat)
        rate = b * n_auv * steps / dt_
        if (bs.status >= 0).any():
            print(f"  warning: {(bs.status >= 0).sum()} of {b} formations diverged")
        res["scaling"][n_auv] = {
            "batch": b,
            "diverged": int((bs.status >= 0).sum()),
            "links": bs.n_links,
            "agent_steps_per_s": rate,
            "us_per_agent_step": 1e6 / rate,
        }
        print(
            f"N = {n_auv:3d} (binary tree, {bs.n_links} links, B = {b}): "
            f"{rate / 1e6:6.3f} M agent-steps/s, {1e6 / rate:.3f} us per agent-step"
        )
    res["env"] = _bench_envs(quick)
    if out is not None:
        atomic.write_text(out, json.dumps(res, indent=1))
    return res


def _bench_envs(quick: bool) -> dict:
    """The RL adapters at the default 0.1 s control period, PPC + RSIOP, zero residuals."""
    import gymnasium as gym
    import numpy as np

    from .pettingzoo_env import parallel_env

    out = {}
    env = parallel_env()
    env.reset(seed=0)
    acts = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    for _ in range(5):
        env.step(acts)
    n = 500 if quick else 2000
    t0 = time.perf_counter()
    for _ in range(n):
        env.step(acts)
    rate = n / (time.perf_counter() - t0)
    out["parallel_env_steps_per_s"] = rate
    print(f"PettingZoo ParallelEnv (4 AUVs, RSIOP): {rate:8.0f} step() calls/s")
    b = 4096
    vec = gym.make_vec(
        "auv_formation_env/Formation-v1", num_envs=b, vectorization_mode="vector_entry_point"
    )
    vec.reset(seed=0)
    a = np.zeros((b, 12), dtype=np.float32)
    vec.step(a)
    m = 3 if quick else 10
    t0 = time.perf_counter()
    for _ in range(m):
        vec.step(a)
    rate = b * m / (time.perf_counter() - t0)
    out["vector_env_steps_per_s_b4096"] = rate
    print(f"vector env B = 4096 (Formation-v1): {rate:8.0f} env-steps/s")
    return out


def _check_writable(out: Path) -> None:
    """``ValueError`` naming ``out`` unless a file of that name can be made there: its folder
    exists and is writable, the name fits the file system, and ``out`` is not a folder."""
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ValueError(f"--out {str(out)!r}: {str(parent)!r} is not a writable directory")
    try:
        limit = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if len(out.name.encode()) > limit:
        raise ValueError(f"--out {str(out)!r}: the name is longer than {limit} bytes")
    if out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a directory; bench writes one JSON file")
