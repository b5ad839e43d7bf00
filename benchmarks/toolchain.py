"""Throughput of the env adapters as MARL toolchains use them, idle and with the other core busy.

Prints (the kernels start no threading layer since issue 29; the line says so):

- ``ParallelEnv.step`` calls/s of one formation (4 AUVs), idle and beside a busy process;
- the SB3 vec env of 32 formations (128 slots) and Gymnasium's ``vector_entry_point`` env of 64
  formations: vec-steps/s idle;
- ``gymnasium.make_vec(..., "async")`` (fork), SuperSuit's ``concat_vec_envs_v1`` (num_cpus=2, if
  installed) and SB3 ``SubprocVecEnv`` (fork, forkserver) with
  two workers of ``FormationSingle-v1``: vec-steps/s idle.

Run: ``python benchmarks/toolchain.py [--quick] [--skip-fork]``. A step of the PettingZoo env is
one control period (0.1 s, 10 kernel steps). Every figure is the best of ``--repeat`` timed runs.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np

ID = "auv_formation_env:auv_formation_env/FormationSingle-v1"


def _busy(stop) -> None:  # pragma: no cover - runs in a child process
    x = 0
    while not stop.is_set():
        x += 1


class Busy:
    """A process that keeps one core busy while the block runs."""

    def __enter__(self):
        ctx = mp.get_context("spawn")
        self.stop = ctx.Event()
        self.proc = ctx.Process(target=_busy, args=(self.stop,), daemon=True)
        self.proc.start()
        time.sleep(0.5)
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()


def _rate(fn, seconds: float, repeat: int) -> float:
    best = 0.0
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            fn()
            n += 1
        best = max(best, n / (time.perf_counter() - t0))
    return best


def parallel_env_rate(seconds: float, repeat: int) -> float:
    import auv_formation_env as afe

    env = afe.parallel_env(scenario="paper")
    env.reset(seed=0)
    act = {a: np.zeros(3, np.float32) for a in env.possible_agents}

    def step():
        _, _, term, trunc, _ = env.step(act)
        if any(term.values()) or any(trunc.values()):
            env.reset(seed=0)

    step()
    return _rate(step, seconds, repeat)


def sb3_vec_rate(seconds: float, repeat: int, b: int = 32) -> float:
    from baselines.sb3_vec_env import FormationSB3VecEnv

    env = FormationSB3VecEnv(num_formations=b, randomize=True)
    env.reset()
    act = np.zeros((env.num_envs, 3), np.float32)
    env.step(act)
    return _rate(lambda: env.step(act), seconds, repeat)


def gym_vector_rate(seconds: float, repeat: int, b: int = 64) -> float:
    import gymnasium as gym

    env = gym.make_vec(
        "auv_formation_env:auv_formation_env/Formation-v1",
        num_envs=b,
        vectorization_mode="vector_entry_point",
    )
    env.reset(seed=0)
    act = np.zeros(env.action_space.shape, np.float32)
    env.step(act)
    return _rate(lambda: env.step(act), seconds, repeat)


def fork_rates(seconds: float, repeat: int) -> dict[str, float]:
    import gymnasium as gym

    out = {}
    env = gym.make_vec(ID, num_envs=2, vectorization_mode="async")
    env.reset(seed=0)
    act = np.zeros(env.action_space.shape, np.float32)
    out["gymnasium make_vec async (fork), 2 workers"] = _rate(
        lambda: env.step(act), seconds, repeat
    )
    env.close()
    try:
        import supersuit as ss
    except ImportError:
        ss = None
    if ss is not None:
        import auv_formation_env as afe

        penv = ss.pettingzoo_env_to_vec_env_v1(afe.parallel_env(scenario="paper"))
        venv = ss.concat_vec_envs_v1(penv, 2, num_cpus=2, base_class="gymnasium")
        venv.reset(seed=0)
        a = np.zeros((venv.num_envs,) + venv.action_space.shape, np.float32)
        out["SuperSuit concat_vec_envs_v1 (num_cpus=2), 2 formations"] = _rate(
            lambda: venv.step(a), seconds, repeat
        )
        venv.close()
    try:
        from stable_baselines3.common.vec_env import SubprocVecEnv
    except ImportError:
        return out
    for method in ("fork", "forkserver"):
        venv = SubprocVecEnv([lambda: gym.make(ID)] * 2, start_method=method)
        venv.reset()
        a = np.zeros((2,) + venv.action_space.shape, np.float32)
        out[f"SB3 SubprocVecEnv ({method}), 2 workers"] = _rate(
            lambda venv=venv, a=a: venv.step(a), seconds, repeat
        )
        venv.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="1 s per timed run instead of 3 s")
    p.add_argument("--repeat", type=int, default=3, help="timed runs per figure (best is kept)")
    p.add_argument("--skip-fork", action="store_true", help="skip the subprocess vector envs")
    args = p.parse_args()
    sec = 1.0 if args.quick else 3.0
    import numba
    from numba.np.ufunc import parallel

    parallel_env_rate(0.2, 1)  # load the kernels
    sb3_vec_rate(0.2, 1)
    layer = numba.threading_layer() if getattr(parallel, "_is_initialized", False) else "none"
    print(
        f"numba {numba.__version__}, threading layer started: {layer}, "
        f"NUMBA_NUM_THREADS={numba.config.NUMBA_NUM_THREADS}, cpus={os.cpu_count()}, "
        f"load {os.getloadavg()[0]:.2f}"
    )
    idle = parallel_env_rate(sec, args.repeat)
    with Busy():
        busy = parallel_env_rate(sec, args.repeat)
    print(
        f"ParallelEnv.step (1 formation, 4 AUVs): idle {idle:,.0f}/s, other core busy "
        f"{busy:,.0f}/s ({busy / idle:.0%} of idle)"
    )
    print(
        f"SB3 vec env, 32 formations (128 slots): {sb3_vec_rate(sec, args.repeat):,.0f} "
        "vec-steps/s idle"
    )
    print(
        f"Gymnasium vector_entry_point, 64 formations: {gym_vector_rate(sec, args.repeat):,.0f}"
        " vec-steps/s idle"
    )
    if not args.skip_fork:
        for name, rate in fork_rates(sec, args.repeat).items():
            print(f"{name}: {rate:,.0f} vec-steps/s idle")


if __name__ == "__main__":
    main()
