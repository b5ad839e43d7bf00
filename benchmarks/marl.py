"""Collection speed for MARL libraries: the native batched TorchRL env against TorchRL's
``PettingZooWrapper`` route (one formation per env). Prints its figures.

    python benchmarks/marl.py [--busy] [--num-envs 64] [--seconds 3] [--repeat 3]

- **native**: ``FormationTorchEnv(num_envs=B).rollout(T, break_when_any_done=False)`` with a
  random policy (the action spec's ``rand``), auto-resets included; agent-steps/s =
  ``B * N * T`` over the wall time.
- **PettingZooWrapper**: ``PettingZooWrapper(parallel_env())`` rollouts the same way (one
  formation), agent-steps/s = ``N * T`` over the wall time.

- **BenchMARL MAPPO** (``--benchmarl``, the ``benchmarl`` extra): frames/s of its collector
  on the ``auv/paper`` task with BenchMARL's default on-policy settings (6,000 frames per
  batch from 10 envs), the best of ``--repeat`` batches after a first one; a frame is one
  formation-step (all its AUVs), as BenchMARL counts.

One torch thread (``torch.set_num_threads(1)``), as a collector on a 2-core machine would run;
the kernel still splits the batch over its own threads. ``--busy`` runs a busy loop in another
process beside the timed parts. Needs the ``marl`` extra (torchrl).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toolchain import Busy  # noqa: E402


def _best_rate(make_rollout, agents_per_step: int, seconds: float, repeat: int) -> float:
    """Best agent-steps/s over ``repeat`` runs of rollouts lasting about ``seconds`` each."""
    best = 0.0
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            n += make_rollout()
        best = max(best, n * agents_per_step / (time.perf_counter() - t0))
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--busy", action="store_true", help="a busy process beside the timed parts")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=50, help="steps per rollout")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--benchmarl", action="store_true", help="also BenchMARL MAPPO's collection")
    args = ap.parse_args(argv)

    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    import auv_formation_env as afe
    from auv_formation_env.torchrl_env import FormationTorchEnv

    torch.set_num_threads(1)
    native = FormationTorchEnv(num_envs=args.num_envs)
    native.set_seed(0)
    wrapped = PettingZooWrapper(afe.parallel_env(), return_state=True)
    wrapped.set_seed(0)
    n = native.n_agents
    t = args.steps

    def run_native() -> int:
        native.rollout(t, break_when_any_done=False)
        return t

    def run_wrapped() -> int:
        wrapped.rollout(t, break_when_any_done=False)
        return t

    run_native(), run_wrapped()  # warm up (kernels loaded, specs built)
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", flush=True)
    with Busy() if args.busy else contextlib.nullcontext():
        label = "beside a busy process" if args.busy else "idle"
        # one after the other in one run: both see the same hour of the machine
        a = _best_rate(run_native, args.num_envs * n, args.seconds, args.repeat)
        w = _best_rate(run_wrapped, n, args.seconds, args.repeat)
        print(
            f"FormationTorchEnv, {args.num_envs} formations x {n} AUVs ({label}): "
            f"{a:,.0f} agent-steps/s ({a / (args.num_envs * n):,.0f} batched steps/s)"
        )
        print(f"PettingZooWrapper(parallel_env()), 1 formation ({label}): {w:,.0f} agent-steps/s")
        print(f"ratio: {a / w:.1f}x")
        if args.benchmarl:
            fps = benchmarl_collection(args.repeat)
            print(f"BenchMARL MAPPO collection, auv/paper ({label}): {fps:,.0f} frames/s")
    return 0


def benchmarl_collection(repeat: int) -> float:
    """Best frames/s of BenchMARL MAPPO's collector over ``repeat`` batches (after one)."""
    import tempfile

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from baselines.benchmarl_tasks import AuvTask

    cfg = ExperimentConfig.get_from_yaml()
    cfg.evaluation, cfg.render, cfg.loggers, cfg.create_json = False, False, [], False
    cfg.save_folder = tempfile.mkdtemp(prefix="bm-bench-")
    cfg.sampling_device = cfg.train_device = "cpu"
    model = MlpConfig.get_from_yaml()
    exp = Experiment(
        task=AuvTask.PAPER.get_from_yaml(), algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model, critic_model_config=model, seed=0, config=cfg,
    )  # fmt: skip
    frames = cfg.on_policy_collected_frames_per_batch
    best, it = 0.0, iter(exp.collector)
    next(it)  # the first batch: compile and warm-up
    for _ in range(repeat):
        t0 = time.perf_counter()
        batch = next(it)
        best = max(best, batch.numel() / (time.perf_counter() - t0))
    exp.collector.shutdown()
    assert frames > 0
    return best


if __name__ == "__main__":
    raise SystemExit(main())
