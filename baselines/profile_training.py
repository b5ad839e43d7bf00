"""How much of SB3 PPO's training wall time the environment takes (prints its figures).

    python -m baselines.profile_training [--steps 300000] [--config PATH]

Times every ``step_wait``/``reset`` of the VecEnv during a PPO run with the v0 policy's
settings (its saved ``config.json``, by default; only the step count is replaced and TensorBoard
is off), after one untimed warm-up step so that no compilation is counted. The rest is SB3
(rollout bookkeeping, the policy's forward passes, the updates).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .config import V0_POLICY, TrainConfig
from .train import make_env, new_model, normalize, set_threads

#: The v0 policy's training settings (:data:`baselines.config.V0_POLICY`).
V0_CONFIG = V0_POLICY.parent / "config.json"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--config", default=str(V0_CONFIG), help="a training config.json")
    p.add_argument("--num-formations", type=int, default=None, help="override the config's")
    args = p.parse_args(argv)
    cfg = TrainConfig.load(args.config)
    if cfg.algo != "ppo":
        p.error(f"{args.config} is a {cfg.algo} config; this profiles PPO")
    over = dict(steps=args.steps, tensorboard=False, resume=None, out="")
    if args.num_formations is not None:
        over["num_formations"] = args.num_formations
    cfg = TrainConfig(**{**cfg.to_dict(), **over})
    print(f"profiling PPO with {args.config}: {cfg.to_dict()}")
    set_threads(cfg.threads)
    env = make_env(cfg)
    # compile (or load from numba's cache) every kernel of a step before timing
    env.reset()
    env.step_async(np.zeros((env.num_envs, *env.action_space.shape), dtype=np.float32))
    env.step_wait()
    figures = profile(cfg, env)
    print(
        f"PPO {figures['timesteps']} timesteps in {figures['total_s']:.1f} s "
        f"({figures['timesteps'] / figures['total_s']:.0f} timesteps/s); environment "
        f"{figures['env_s']:.1f} s = {figures['share_pct']:.1f} % of the wall time "
        f"({figures['env_calls']} step_wait and {figures['resets']} reset calls timed)"
    )
    env_ms, sb3_ms = figures["env_ms_per_step"], figures["sb3_ms_per_step"]
    print(
        f"per VecEnv step ({env.num_envs} transitions): environment {env_ms:.2f} ms, "
        f"SB3 {sb3_ms:.2f} ms (rollout and updates); 25 % would need the environment "
        f"<= {sb3_ms / 3:.2f} ms"
    )
    return 0


def profile(cfg: TrainConfig, env) -> dict:
    """Train ``cfg``'s PPO on ``env`` (warmed up), timing every ``step_wait`` and ``reset`` of
    the environment; returns the figures: ``timesteps``, ``total_s`` and ``env_s`` [s],
    ``share_pct`` (100 env_s / total_s), ``env_calls`` (step_wait calls; every VecEnv step
    of the run), ``resets``, ``env_ms_per_step`` and ``sb3_ms_per_step`` [ms]."""
    spent = [0.0]
    calls = {"step": 0, "reset": 0}
    step_wait, reset = env.step_wait, env.reset

    def timed_step_wait():
        t0 = time.perf_counter()
        out = step_wait()
        spent[0] += time.perf_counter() - t0
        calls["step"] += 1
        return out

    def timed_reset():
        t0 = time.perf_counter()
        out = reset()
        spent[0] += time.perf_counter() - t0
        calls["reset"] += 1
        return out

    env.step_wait, env.reset = timed_step_wait, timed_reset
    # the training's own model and reward normalisation; only the environment is timed
    model = new_model(cfg, normalize(cfg, env))
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.steps)
    total = time.perf_counter() - t0
    steps = max(1, model.num_timesteps // env.num_envs)
    return {
        "timesteps": int(model.num_timesteps),
        "total_s": total,
        "env_s": spent[0],
        "share_pct": 100.0 * spent[0] / total,
        "env_calls": calls["step"],
        "resets": calls["reset"],
        "env_ms_per_step": 1e3 * spent[0] / steps,
        "sb3_ms_per_step": 1e3 * (total - spent[0]) / steps,
    }


if __name__ == "__main__":
    raise SystemExit(main())
