"""How much of SB3 PPO's training wall time the environment takes (prints its figures).

    python -m baselines.profile_training [--steps 300000] [--config PATH]

Times every ``step_wait``/``reset`` of the VecEnv during a PPO run with the shipped policy's
settings (its saved ``config.json``, by default; only the step count is replaced and TensorBoard
is off), after one untimed warm-up step so that no compilation is counted. The rest is SB3
(rollout bookkeeping, the policy's forward passes, the updates).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .benchmark import SHIPPED_POLICY
from .config import TrainConfig
from .train import make_env, new_model, normalize, set_threads

#: The shipped policy's training settings.
SHIPPED_CONFIG = SHIPPED_POLICY.parent / "config.json"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--config", default=str(SHIPPED_CONFIG), help="a training config.json")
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
    spent = [0.0]
    step_wait, reset = env.step_wait, env.reset

    def timed_step_wait():
        t0 = time.perf_counter()
        out = step_wait()
        spent[0] += time.perf_counter() - t0
        return out

    def timed_reset():
        t0 = time.perf_counter()
        out = reset()
        spent[0] += time.perf_counter() - t0
        return out

    env.step_wait, env.reset = timed_step_wait, timed_reset
    # the training's own model and reward normalisation; only the environment is timed
    model = new_model(cfg, normalize(cfg, env))
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.steps)
    total = time.perf_counter() - t0
    print(
        f"PPO {model.num_timesteps} timesteps in {total:.1f} s "
        f"({model.num_timesteps / total:.0f} timesteps/s); environment {spent[0]:.1f} s "
        f"= {100 * spent[0] / total:.1f} % of the wall time"
    )
    steps = max(1, model.num_timesteps // env.num_envs)
    env_ms, sb3_ms = 1e3 * spent[0] / steps, 1e3 * (total - spent[0]) / steps
    print(
        f"per VecEnv step ({env.num_envs} transitions): environment {env_ms:.2f} ms, "
        f"SB3 {sb3_ms:.2f} ms (rollout and updates); 25 % would need the environment "
        f"<= {sb3_ms / 3:.2f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
