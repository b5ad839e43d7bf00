"""Train a residual policy shared by all AUVs with PPO or SAC (stable-baselines3).

    python -m baselines.train --algo ppo --scenario randomized --steps 200000 --out runs/ppo

(or ``auv-formation train ...``). Writes ``out/model.zip``, ``out/config.json``,
``out/checkpoints/`` and TensorBoard logs in ``out/tb``. ``--resume CHECKPOINT.zip`` continues a
run: the step count goes on from the checkpoint's.
"""

from __future__ import annotations

import argparse
import json
import signal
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


def normalize(cfg: TrainConfig, env):
    """``env`` with the config's reward normalisation (``VecNormalize``, rewards only)."""
    if not cfg.normalize_reward:
        return env
    from stable_baselines3.common.vec_env import VecNormalize

    return VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.gamma)


def new_model(cfg: TrainConfig, env, tensorboard_log: str | None = None):
    """A fresh SB3 PPO or SAC model with every setting of the config, on the CPU."""
    from stable_baselines3 import PPO, SAC

    common: dict[str, Any] = dict(
        seed=cfg.seed,
        learning_rate=cfg.learning_rate,
        gamma=cfg.gamma,
        batch_size=cfg.batch_size,
        tensorboard_log=tensorboard_log,
        policy_kwargs=dict(net_arch=list(cfg.net_arch)),
        verbose=0,
        device="cpu",
    )
    if cfg.algo == "ppo":
        common["policy_kwargs"]["log_std_init"] = cfg.log_std_init
        return PPO("MlpPolicy", env, n_steps=cfg.n_steps, n_epochs=cfg.n_epochs, **common)
    return SAC(
        "MlpPolicy",
        env,
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts,
        train_freq=cfg.train_freq,
        **common,
    )


class _Progress:
    """A tqdm progress bar as an SB3 callback (SB3's own needs rich)."""

    def __new__(cls, total: int, start: int):
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm.auto import tqdm

        class Bar(BaseCallback):
            def _on_training_start(self) -> None:
                self.bar = tqdm(total=total, initial=start, unit="step", desc="train")

            def _on_step(self) -> bool:
                # update() redraws at most every mininterval; refresh() redrew on every call
                self.bar.update(self.num_timesteps - self.bar.n)
                return True

            def _on_training_end(self) -> None:
                self.bar.close()

        return Bar()


def _resolve_resume(cfg: TrainConfig, out: Path) -> str | None:
    """``--resume auto`` picks the newest checkpoint in ``out/checkpoints`` (None if none)."""
    if cfg.resume != "auto":
        if cfg.resume and not Path(cfg.resume).exists():
            raise FileNotFoundError(f"no checkpoint {cfg.resume!r} to resume from")
        return cfg.resume
    found = sorted(
        (out / "checkpoints").glob(f"{cfg.algo}_*_steps.zip"),
        key=lambda p: int(p.stem.split("_")[-2]),
    )
    return str(found[-1]) if found else None


def save_model(model, path: Path) -> Path:
    """``model.save`` atomically (SB3 writes the zip in place)."""
    tmp = path.with_name(f".{path.stem}.tmp.zip")
    model.save(tmp)
    return atomic.replace_from(tmp, path)


def save_vecnormalize(env, path: Path) -> Path:
    """The reward-normalisation statistics, atomically."""
    tmp = path.with_name(f".{path.name}.tmp")
    env.save(str(tmp))
    return atomic.replace_from(tmp, path)


class _Checkpointer:
    """Every ``every`` calls (and on a signal), save model, normalisation statistics and SAC's
    replay buffer atomically as ``{algo}_{steps}_steps.zip`` and friends."""

    def __new__(cls, directory: Path, cfg: TrainConfig, env, every: int, stop: dict):
        from stable_baselines3.common.callbacks import BaseCallback

        class Checkpointer(BaseCallback):
            def save(self, model=None) -> Path:
                model = model or self.model
                directory.mkdir(parents=True, exist_ok=True)
                steps = int(model.num_timesteps)
                path = directory / f"{cfg.algo}_{steps}_steps.zip"
                save_model(model, path)
                if cfg.normalize_reward:
                    save_vecnormalize(env, directory / f"{cfg.algo}_vecnormalize_{steps}_steps.pkl")
                if cfg.algo == "sac":
                    tmp = directory / f".{cfg.algo}_replay_buffer_{steps}_steps.tmp.pkl"
                    model.save_replay_buffer(tmp)
                    atomic.replace_from(
                        tmp, directory / f"{cfg.algo}_replay_buffer_{steps}_steps.pkl"
                    )
                return path

            def _on_step(self) -> bool:
                if self.n_calls % every == 0:
                    self.save()
                return stop["signal"] is None

        return Checkpointer()


def train(cfg: TrainConfig, progress: bool = True) -> Path:
    """Run one training; returns the path of the saved model."""
    set_threads(cfg.threads)
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    print("training config:\n" + json.dumps(cfg.to_dict(), indent=1))
    cfg.save(out / "config.json")
    from stable_baselines3.common.vec_env import VecNormalize

    resume = _resolve_resume(cfg, out)
    env = normalize(cfg, make_env(cfg))
    if cfg.normalize_reward and resume:
        ck = Path(resume)
        stats = ck.with_name(
            ck.stem.replace(f"{cfg.algo}_", f"{cfg.algo}_vecnormalize_", 1) + ".pkl"
        )
        if not stats.exists():
            stats = ck.with_suffix(".vecnormalize.pkl")
        if stats.exists():
            env = VecNormalize.load(str(stats), env.venv)
    algo = {"ppo": PPO, "sac": SAC}[cfg.algo]
    tb = str(out / "tb") if cfg.tensorboard else None
    if resume:
        model = algo.load(resume, env=env, tensorboard_log=tb)
        if cfg.algo == "sac":
            buf = Path(resume).with_name(
                Path(resume).stem.replace(f"{cfg.algo}_", f"{cfg.algo}_replay_buffer_", 1) + ".pkl"
            )
            if buf.exists():
                model.load_replay_buffer(buf)
    else:
        model = new_model(cfg, env, tensorboard_log=tb)
    start = int(model.num_timesteps)
    stop = {"signal": None}

    def on_signal(signum, frame):  # noqa: ARG001 - signal handler signature
        stop["signal"] = signum

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    ckpt = _Checkpointer(
        out / "checkpoints", cfg, env, max(1, cfg.checkpoint_every // env.num_envs), stop
    )
    callbacks = [ckpt]
    if progress:
        callbacks.append(_Progress(cfg.steps, start))
    t0 = time.perf_counter()
    try:
        model.learn(
            total_timesteps=max(0, cfg.steps - start),
            callback=CallbackList(callbacks),
            reset_num_timesteps=False,
            tb_log_name=cfg.algo,
        )
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    wall = time.perf_counter() - t0
    stats = {"timesteps": int(model.num_timesteps), "wall_s": wall, "resumed_from": start}
    if stop["signal"] is not None:
        last = ckpt.save(model)
        stats["interrupted_by_signal"] = int(stop["signal"])
        atomic.write_text(out / "train_stats.json", json.dumps(stats, indent=1))
        print(
            f"interrupted at {model.num_timesteps} timesteps; checkpoint {last}; "
            f"continue with --resume {last} (or --resume auto)"
        )
        return last
    path = out / "model.zip"
    save_model(model, path)
    if cfg.normalize_reward:
        save_vecnormalize(env, path.with_suffix(".vecnormalize.pkl"))
    atomic.write_text(out / "train_stats.json", json.dumps(stats, indent=1))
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
