"""Train a residual policy shared by all AUVs with PPO or SAC (stable-baselines3).

    python -m baselines.train --algo ppo --scenario randomized --steps 200000 --out runs/ppo

(or ``auv-formation train ...``). Writes ``out/model.zip``, ``out/config.json``,
``out/checkpoints/`` and TensorBoard logs in ``out/tb``. ``--resume CHECKPOINT.zip`` continues a
run: the step count goes on from the checkpoint's.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from auv_formation_env import atomic
from auv_formation_env.env_core import RandomizeSpec

from .config import TrainConfig

__all__ = ["train", "train_distribution", "make_env", "main"]

_THREADS_SET = False


def set_threads(n: int) -> None:
    """Set torch's thread count once per process (changing it later is unsafe)."""
    global _THREADS_SET
    import torch

    if not _THREADS_SET:
        torch.set_num_threads(n)
        _THREADS_SET = True


def train_distribution() -> RandomizeSpec:
    """The training distribution: the paper's formation (its time-varying offsets) with delays
    0.5-5 s, 0-50 % bursty loss, currents 0-3x and +-1 m initial offsets. The benchmark draws its
    test scenarios from seeds training never uses (:data:`config.TEST_SEED_BASE`)."""
    return RandomizeSpec(
        delay=(0.5, 5.0), loss=(0.0, 0.5), current_scale=(0.0, 3.0), shapes=(), initial_spread=1.0
    )


def make_env(cfg: TrainConfig):
    """The SB3 VecEnv of a config."""
    from .sb3_vec_env import FormationSB3VecEnv

    kwargs: dict[str, Any] = dict(
        horizon=cfg.horizon,
        control_period=cfg.control_period,
        residual_authority=cfg.residual_authority,
        action_mode="residual",
    )
    if cfg.scenario == "randomized":
        kwargs["randomize"] = train_distribution()
    else:
        kwargs["scenario"] = cfg.scenario
    return FormationSB3VecEnv(num_formations=cfg.num_formations, seed=cfg.seed, **kwargs)


class _Progress:
    """A tqdm progress bar as an SB3 callback (SB3's own needs rich)."""

    def __new__(cls, total: int, start: int):
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm.auto import tqdm

        class Bar(BaseCallback):
            def _on_training_start(self) -> None:
                self.bar = tqdm(total=total, initial=start, unit="step", desc="train")

            def _on_step(self) -> bool:
                self.bar.n = self.num_timesteps
                self.bar.refresh()
                return True

            def _on_training_end(self) -> None:
                self.bar.close()

        return Bar()


def train(cfg: TrainConfig, progress: bool = True) -> Path:
    """Run one training; returns the path of the saved model."""
    set_threads(cfg.threads)
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    print("training config:\n" + json.dumps(cfg.to_dict(), indent=1))
    cfg.save(out / "config.json")
    from stable_baselines3.common.vec_env import VecNormalize

    env = make_env(cfg)
    if cfg.normalize_reward:
        env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.gamma)
        if cfg.resume:
            ck = Path(cfg.resume)
            stats = ck.with_name(
                ck.stem.replace(f"{cfg.algo}_", f"{cfg.algo}_vecnormalize_", 1) + ".pkl"
            )
            if not stats.exists():
                stats = ck.with_suffix(".vecnormalize.pkl")
            if stats.exists():
                env = VecNormalize.load(str(stats), env.venv)
    algo = {"ppo": PPO, "sac": SAC}[cfg.algo]
    tb = str(out / "tb") if cfg.tensorboard else None
    if cfg.resume:
        model = algo.load(cfg.resume, env=env, tensorboard_log=tb)
        if cfg.algo == "sac":
            buf = Path(cfg.resume).with_name(
                Path(cfg.resume).stem.replace(cfg.algo, f"{cfg.algo}_replay_buffer") + ".pkl"
            )
            if buf.exists():
                model.load_replay_buffer(buf)
    else:
        common = dict(
            seed=cfg.seed,
            learning_rate=cfg.learning_rate,
            gamma=cfg.gamma,
            batch_size=cfg.batch_size,
            tensorboard_log=tb,
            policy_kwargs=dict(net_arch=list(cfg.net_arch)),
            verbose=0,
            device="cpu",
        )
        if cfg.algo == "ppo":
            common["policy_kwargs"]["log_std_init"] = cfg.log_std_init
            model = PPO("MlpPolicy", env, n_steps=cfg.n_steps, n_epochs=cfg.n_epochs, **common)
        else:
            model = SAC(
                "MlpPolicy",
                env,
                buffer_size=cfg.buffer_size,
                learning_starts=cfg.learning_starts,
                train_freq=cfg.train_freq,
                **common,
            )
    start = int(model.num_timesteps)
    callbacks = [
        CheckpointCallback(
            save_freq=max(1, cfg.checkpoint_every // env.num_envs),
            save_path=str(out / "checkpoints"),
            name_prefix=cfg.algo,
            save_replay_buffer=cfg.algo == "sac",
            save_vecnormalize=cfg.normalize_reward,
        )
    ]
    if progress:
        callbacks.append(_Progress(cfg.steps, start))
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=max(0, cfg.steps - start),
        callback=CallbackList(callbacks),
        reset_num_timesteps=False,
        tb_log_name=cfg.algo,
    )
    wall = time.perf_counter() - t0
    path = out / "model.zip"
    model.save(path)
    if cfg.normalize_reward:
        env.save(str(path.with_suffix(".vecnormalize.pkl")))
    atomic.write_text(
        out / "train_stats.json",
        json.dumps(
            {"timesteps": int(model.num_timesteps), "wall_s": wall, "resumed_from": start}, indent=1
        ),
    )
    print(f"saved {path} after {model.num_timesteps} timesteps ({wall:.0f} s)")
    return path


def build_parser() -> argparse.ArgumentParser:
    """Arguments: one per :class:`TrainConfig` field."""
    p = argparse.ArgumentParser(prog="train", description="Train a residual policy (SB3).")
    defaults = TrainConfig()
    for f in fields(TrainConfig):
        name = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            p.add_argument(name, type=lambda s: s.lower() in ("1", "true", "yes"), default=default)
        elif isinstance(default, list):
            p.add_argument(name, type=int, nargs="+", default=default)
        elif f.name == "resume":
            p.add_argument(name, type=str, default=None)
        else:
            p.add_argument(name, type=type(default), default=default)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    args = vars(build_parser().parse_args(argv))
    quiet = args.pop("quiet")
    train(TrainConfig(**args), progress=not quiet)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
