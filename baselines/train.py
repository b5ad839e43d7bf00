"""Train a residual policy shared by all AUVs with PPO or SAC (stable-baselines3).

    python -m baselines.train --algo ppo --scenario randomized --steps 200000 --out runs/ppo

(or ``auv-formation train ...``). Writes ``out/model.zip``, ``out/config.json``,
``out/checkpoints/`` and TensorBoard logs in ``out/tb``. ``--resume CHECKPOINT.zip`` continues a
run: the step count goes on from the checkpoint's.

A run owns its directory (:mod:`baselines.rundir`): ``config.json`` and every checkpoint carry
its run id; a fresh run refuses a directory holding another run (unless ``--overwrite``), and
``--resume auto`` resumes only the checkpoints of the run in ``out``, newest intact one first.
A signal (SIGINT, SIGTERM) saves a checkpoint and exits ``128 + signal`` (130 for Ctrl-C),
never 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from auv_formation_env import atomic

from .config import (
    PAPER_N,
    SIZE_SEED_STRIDE,
    TIERS,
    TrainConfig,
    fleet_scenario,
    train_distribution,
)
from .policy_io import (
    UnsafePolicyError,
    load_replay_buffer,
    load_sb3,
    load_vecnormalize,
    save_replay_buffer,
    save_vecnormalize,
)
from .rundir import (
    checkpoint_info,
    claim_run,
    companion_file,
    drop_lock,
    resume_settings,
    stamp_run,
    take_lock,
)

__all__ = ["train", "train_distribution", "make_env", "main"]

_THREADS_SET = False


def set_threads(n: int) -> None:
    """Set torch's thread count once per process (changing it later is unsafe)."""
    global _THREADS_SET
    import torch

    if not _THREADS_SET:
        torch.set_num_threads(n)
        _THREADS_SET = True


def make_env(cfg: TrainConfig):
    """The SB3 VecEnv of a config: its episodes (:meth:`TrainConfig.episodes`: a tier's for a
    specialist), one vector env per formation size."""
    from .sb3_vec_env import ConcatSB3VecEnv, FormationSB3VecEnv

    scenario, spec, seed_high = cfg.episodes()
    kwargs: dict[str, Any] = dict(
        horizon=cfg.horizon,
        control_period=cfg.control_period,
        residual_authority=cfg.residual_authority,
        action_mode="residual",
        controller=cfg.controller(),
        reward=cfg.reward(),
        randomize=spec,
        slot_history=cfg.slot_history,
        slot_history_stride=cfg.slot_history_stride,
        oracle_slots=cfg.oracle_slots,
        episode_seed_high=seed_high,
    )
    if scenario is not None:  # a tier's: one size
        return FormationSB3VecEnv(
            num_formations=cfg.formations_per_size()[cfg.sizes[0]],
            seed=cfg.seed,
            scenario=scenario,
            **kwargs,
        )
    if cfg.scenario != "randomized":
        kwargs["scenario"] = cfg.scenario
    if cfg.sizes == [PAPER_N]:
        return FormationSB3VecEnv(num_formations=cfg.num_formations, seed=cfg.seed, **kwargs)
    envs = [
        FormationSB3VecEnv(
            num_formations=formations,
            seed=cfg.seed + k * SIZE_SEED_STRIDE,
            **kwargs,
            **({} if n == PAPER_N else {"scenario": fleet_scenario(n)}),
        )
        for k, (n, formations) in enumerate(cfg.formations_per_size().items())
    ]
    return ConcatSB3VecEnv(envs)


def normalize(cfg: TrainConfig, env):
    """``env`` with the config's reward normalisation (``VecNormalize``, rewards only)."""
    if not cfg.normalize_reward:
        return env
    from stable_baselines3.common.vec_env import VecNormalize

    return VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.gamma)


def new_model(cfg: TrainConfig, env, tensorboard_log: str | None = None):
    """A fresh SB3 PPO or SAC model (or sb3-contrib's RecurrentPPO) with every setting of the
    config, on the CPU."""
    from .policy_io import sb3_class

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
    if cfg.algo in ("ppo", "recurrent_ppo"):
        common["policy_kwargs"]["log_std_init"] = cfg.log_std_init
        policy = "MlpPolicy"
        if cfg.algo == "recurrent_ppo":
            common["policy_kwargs"]["lstm_hidden_size"] = cfg.lstm_hidden_size
            policy = "MlpLstmPolicy"
        return sb3_class(cfg.algo)(
            policy, env, n_steps=cfg.n_steps, n_epochs=cfg.n_epochs, **common
        )
    return sb3_class("sac")(
        "MlpPolicy",
        env,
        buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts,
        train_freq=cfg.train_freq,
        **common,
    )


def planned_timesteps(cfg: TrainConfig, start: int, n_envs: int) -> int:
    """The step count a run of ``cfg`` from ``start`` ends at: SB3 stops at the first whole
    rollout (PPO: ``n_steps`` per slot) or collection (SAC: ``train_freq`` steps of every slot)
    at or past ``cfg.steps``."""
    unit = n_envs * (cfg.train_freq if cfg.algo == "sac" else cfg.n_steps)
    remaining = max(0, cfg.steps - start)
    return start + -(-remaining // unit) * unit


class _Progress:
    """A tqdm progress bar as an SB3 callback (SB3's own needs rich); its total is the step
    count the run really ends at (:func:`planned_timesteps`), so it never runs past it."""

    def __new__(cls, total: int, start: int):
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm.auto import tqdm

        class Bar(BaseCallback):
            def _on_training_start(self) -> None:
                self.bar = tqdm(total=total, initial=start, unit="step", desc="train")

            def _on_step(self) -> bool:
                # update() redraws at most every mininterval; refresh() redrew on every call
                self.bar.update(min(self.num_timesteps, total) - self.bar.n)
                return True

            def _on_training_end(self) -> None:
                self.bar.close()

        return Bar()


class TrainingInterrupted(Exception):
    """Training stopped on a signal; a checkpoint was saved (``checkpoint``, ``signum``)."""

    def __init__(self, signum: int, checkpoint: Path, timesteps: int) -> None:
        self.signum, self.checkpoint, self.timesteps = int(signum), Path(checkpoint), timesteps
        super().__init__(
            f"interrupted by signal {self.signum} at {timesteps} timesteps; checkpoint "
            f"{checkpoint}; continue with --resume auto"
        )


def save_model(model, path: Path, meta: dict[str, Any] | None = None) -> Path:
    """``model.save`` atomically (SB3 writes the zip in place), stamped with ``meta``."""
    import os

    tmp = path.with_name(f".{path.stem}.tmp.zip")
    model.save(tmp)
    if meta is not None:
        stamp_run(tmp, {**meta, "steps": int(model.num_timesteps)})
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    return atomic.replace_from(tmp, path)


class _Checkpointer:
    """Every ``every`` calls (and on a signal), save model, normalisation statistics and SAC's
    replay buffer atomically as ``{algo}_{steps}_steps.zip`` and friends, the zip stamped with
    the run id."""

    def __new__(cls, directory: Path, cfg: TrainConfig, env, every: int, stop: dict):
        from stable_baselines3.common.callbacks import BaseCallback

        meta = {"run_id": cfg.run_id, "algo": cfg.algo}

        class Checkpointer(BaseCallback):
            def save(self, model=None) -> Path:
                model = model or self.model
                directory.mkdir(parents=True, exist_ok=True)
                steps = int(model.num_timesteps)
                # the statistics first: a checkpoint zip never exists without its companions
                if cfg.normalize_reward:
                    save_vecnormalize(
                        env, directory / f"{cfg.algo}_vecnormalize_{steps}_steps.json"
                    )
                if cfg.algo == "sac":
                    save_replay_buffer(
                        model, directory / f"{cfg.algo}_replay_buffer_{steps}_steps.npz"
                    )
                path = directory / f"{cfg.algo}_{steps}_steps.zip"
                save_model(model, path, meta)
                return path

            def _on_step(self) -> bool:
                if self.n_calls % every == 0:
                    self.save()
                return stop["signal"] is None

        return Checkpointer()


def _load_resume(
    cfg: TrainConfig, candidates: list[Path], env, tb: str | None, allow_pickle: bool = False
):
    """The model (and env with its statistics) of the newest loadable candidate, loaded without
    unpickling (:mod:`baselines.policy_io`) unless ``allow_pickle``; an unreadable one
    (truncated, corrupt) is reported and the previous one tried."""
    errors = []
    for ck in candidates:
        try:
            checkpoint_info(ck)
            use_env = env
            if cfg.normalize_reward:
                stats = companion_file(ck, cfg.algo, "vecnormalize")
                if stats is None:
                    raise ValueError("its reward-normalisation statistics are missing")
                use_env = load_vecnormalize(stats, env.venv, allow_pickle=allow_pickle)
            model = load_sb3(
                ck, algo=cfg.algo, env=use_env, allow_pickle=allow_pickle, training=True,
                train_freq=cfg.train_freq, tensorboard_log=tb,
            )  # fmt: skip
            if cfg.algo == "sac":
                buf = companion_file(ck, cfg.algo, "replay_buffer")
                if buf is not None:
                    load_replay_buffer(model, buf, allow_pickle=allow_pickle)
        except UnsafePolicyError:
            raise
        except Exception as exc:  # noqa: BLE001 - any failure: report it, try the previous one
            errors.append(f"{ck.name}: {exc}")
            if len(candidates) > 1:
                print(f"cannot resume from {ck} ({exc}); trying the previous checkpoint")
            continue
        return model, use_env, ck
    if len(candidates) == 1 and cfg.resume not in (None, "auto"):
        raise ValueError(f"cannot resume from {candidates[0]}: {errors[0]}")
    raise ValueError("no checkpoint could be loaded: " + "; ".join(errors))


def train(
    cfg: TrainConfig, progress: bool = True, overwrite: bool = False, allow_pickle: bool = False
) -> Path:
    """Run one training; returns the path of the saved model.

    The run owns ``cfg.out``: a fresh run refuses a directory that holds another run unless
    ``overwrite`` (which deletes that run's files first); ``cfg.resume == "auto"`` continues
    the run in ``cfg.out`` from its newest intact checkpoint (falling back to older ones).
    Checkpoints load without unpickling; ``allow_pickle`` also loads the ``.pkl`` statistics
    and replay buffers of older runs (trusted files only).

    One writer per folder: the training holds a lock file in ``cfg.out`` (its pid and host)
    while it runs; a second training into the same folder is refused, naming the first, and
    a lock left by a training that is no longer running is reported with how to clear it.

    Raises:
        baselines.rundir.RunDirectoryError: ``cfg.out`` holds another run, or another
            training is using it.
        TrainingInterrupted: SIGINT or SIGTERM stopped it (a checkpoint was saved first).
    """
    set_threads(cfg.threads)

    out = Path(cfg.out)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    lock = take_lock(out)
    try:
        return _train_locked(cfg, out, progress, overwrite, allow_pickle)
    finally:
        drop_lock(lock)
        if made and not any(out.iterdir()):
            out.rmdir()  # refused before anything was written: leave no empty folder


def _train_locked(
    cfg: TrainConfig, out: Path, progress: bool, overwrite: bool, allow_pickle: bool
) -> Path:
    """:func:`train` once this process holds ``out``'s lock."""
    from stable_baselines3.common.callbacks import CallbackList

    had_run = (out / "config.json").is_file()
    run_id, candidates = claim_run(cfg, out, overwrite)
    cfg.run_id = run_id
    print("training config:\n" + json.dumps(cfg.to_dict(), indent=1))
    cfg.save(out / "config.json")
    env = normalize(cfg, make_env(cfg))
    tb = str(out / "tb") if cfg.tensorboard else None
    resumed = None
    if candidates:
        model, env, resumed = _load_resume(cfg, candidates, env, tb, allow_pickle)
        print(f"resuming run {run_id} from {resumed} ({model.num_timesteps} timesteps)")
    else:
        if cfg.resume == "auto" and had_run:
            print(f"--resume auto: run {run_id} has no checkpoint in {out}; starting it afresh")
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
        callbacks.append(_Progress(planned_timesteps(cfg, start, env.num_envs), start))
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
    stats = {
        "run_id": run_id,
        "timesteps": int(model.num_timesteps),
        "wall_s": wall,
        "resumed_from": start,
        "resumed_from_checkpoint": None if resumed is None else str(resumed),
    }
    if stop["signal"] is not None:
        last = ckpt.save(model)
        stats["interrupted_by_signal"] = int(stop["signal"])
        atomic.write_text(out / "train_stats.json", json.dumps(stats, indent=1))
        raise TrainingInterrupted(stop["signal"], last, int(model.num_timesteps))
    path = out / "model.zip"
    if cfg.normalize_reward:
        save_vecnormalize(env, path.with_suffix(".vecnormalize.json"))
    save_model(model, path, {"run_id": run_id, "algo": cfg.algo})
    atomic.write_text(out / "train_stats.json", json.dumps(stats, indent=1))
    print(f"saved {path} after {model.num_timesteps} timesteps ({wall:.0f} s)")
    return path


def _bool(v: str) -> bool:
    """An argparse type: true/false, yes/no, on/off or 1/0 (anything else is an error)."""
    low = v.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {v!r}")


def build_parser(prog: str = "train") -> argparse.ArgumentParser:
    """Arguments: one per :class:`TrainConfig` field (but ``run_id``; help lines in
    :data:`baselines.config.HELP`), and ``--overwrite``."""
    from auv_formation_env.cli import HelpFormatter

    from .config import HELP
    from .policy_io import PICKLE_WARNING

    p = argparse.ArgumentParser(
        prog=prog,
        description="Train a residual policy (SB3). The run owns --out: a fresh run needs a new "
        "or empty directory (or --overwrite); --resume auto continues the run there.",
        epilog=PICKLE_WARNING
        + "\n\nexample:\n  "
        + prog
        + " --algo ppo --scenario randomized --steps 200000 "
        "--num-formations 16 --out runs/ppo",
        formatter_class=HelpFormatter,
    )
    defaults = TrainConfig()
    for f in fields(TrainConfig):
        if f.name == "run_id":
            continue
        name = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        text = HELP[f.name]
        if isinstance(default, bool):
            p.add_argument(name, type=_bool, default=default, metavar="{true,false}", help=text)
        elif isinstance(default, list):
            p.add_argument(name, type=int, nargs="+", default=default, help=text)
        elif f.name == "resume":
            p.add_argument(name, type=str, default=None, help=text)
        elif f.name == "tier":
            p.add_argument(name, default=None, choices=list(TIERS), metavar="TIER", help=text)
        else:
            p.add_argument(name, type=type(default), default=default, help=text)
    p.add_argument("--quiet", action="store_true", help="no progress bar (default: shown)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out (deletes its model, checkpoints and logs) "
        "(default: refuse a directory holding another run)",
    )
    p.add_argument(
        "--allow-pickle",
        action="store_true",
        help="--resume: also load the .pkl statistics and replay buffers of older runs (pickles "
        "can run code; only for files you trust) (default: refused)",
    )
    return p


def main(argv=None, prog: str = "train") -> int:
    """``train`` on the command line: 0 when the model is saved, 2 on bad input, 128 + the
    signal number (130 for Ctrl-C) when interrupted (after saving a checkpoint)."""
    parser = build_parser(prog)
    args = vars(parser.parse_args(argv))
    quiet = args.pop("quiet")
    overwrite = args.pop("overwrite")
    allow_pickle = args.pop("allow_pickle")
    if args.get("resume") is not None:
        # a resume keeps the run's settings: only the options given on the command line count
        explicit = build_parser(prog)
        for action in explicit._actions:
            action.default = argparse.SUPPRESS
        given = vars(explicit.parse_args(argv))
        for k in ("quiet", "overwrite", "allow_pickle"):
            given.pop(k, None)
        try:
            args = resume_settings({**given, "out": args["out"]}, Path(args["out"]))
        except ValueError as exc:
            parser.error(str(exc))
    try:
        cfg = TrainConfig(**args)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        train(cfg, progress=not quiet, overwrite=overwrite, allow_pickle=allow_pickle)
    except TrainingInterrupted as exc:
        print(f"{prog}: {exc}")
        return 128 + exc.signum
    except KeyboardInterrupt:  # before training started: nothing to save
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
