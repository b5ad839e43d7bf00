"""Train a residual policy shared by all AUVs with PPO or SAC (stable-baselines3).

    python -m baselines.train --algo ppo --scenario randomized --steps 200000 --out runs/ppo

(or ``auv-formation train ...``). Writes ``out/model.zip``, ``out/config.json``,
``out/checkpoints/`` and TensorBoard logs in ``out/tb``. ``--resume CHECKPOINT.zip`` continues a
run: the step count goes on from the checkpoint's.

A run owns its directory: ``config.json`` and every checkpoint carry its run id; a fresh run
refuses a directory holding another run (unless ``--overwrite``), and ``--resume auto`` resumes
only the checkpoints of the run in ``out``, newest intact one first. A signal (SIGINT, SIGTERM)
saves a checkpoint and exits ``128 + signal`` (130 for Ctrl-C), never 0.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from auv_formation_env import atomic
from auv_formation_env.env_core import RandomizeSpec

from .config import PAPER_N, SIZE_SEED_STRIDE, TrainConfig, fleet_scenario
from .policy_io import (
    UnsafePolicyError,
    load_replay_buffer,
    load_sb3,
    load_vecnormalize,
    save_replay_buffer,
    save_vecnormalize,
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


def train_distribution() -> RandomizeSpec:
    """The training distribution: the paper's formation (its time-varying offsets) with delays
    0.5-5 s, 0-50 % bursty loss, currents 0-3x and +-1 m initial offsets. The benchmark draws its
    test scenarios from seeds training never uses (:data:`config.TEST_SEED_BASE`)."""
    return RandomizeSpec(
        delay=(0.5, 5.0), loss=(0.0, 0.5), current_scale=(0.0, 3.0), shapes=(), initial_spread=1.0
    )


def make_env(cfg: TrainConfig):
    """The SB3 VecEnv of a config."""
    from .sb3_vec_env import ConcatSB3VecEnv, FormationSB3VecEnv

    kwargs: dict[str, Any] = dict(
        horizon=cfg.horizon,
        control_period=cfg.control_period,
        residual_authority=cfg.residual_authority,
        action_mode="residual",
        controller=cfg.controller(),
        reward=cfg.reward(),
    )
    if cfg.scenario == "randomized":
        kwargs["randomize"] = train_distribution()
    else:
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


def planned_timesteps(cfg: TrainConfig, start: int, n_envs: int) -> int:
    """The step count a run of ``cfg`` from ``start`` ends at: SB3 stops at the first whole
    rollout (PPO: ``n_steps`` per slot) or collection (SAC: ``train_freq`` steps of every slot)
    at or past ``cfg.steps``."""
    unit = n_envs * (cfg.n_steps if cfg.algo == "ppo" else cfg.train_freq)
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


#: The member of every checkpoint (and of ``model.zip``) naming the run that wrote it.
RUN_MEMBER = "auv_formation_run.json"


class RunDirectoryError(ValueError):
    """``--out`` holds another run, or a checkpoint belongs to another run."""


class TrainingInterrupted(Exception):
    """Training stopped on a signal; a checkpoint was saved (``checkpoint``, ``signum``)."""

    def __init__(self, signum: int, checkpoint: Path, timesteps: int) -> None:
        self.signum, self.checkpoint, self.timesteps = int(signum), Path(checkpoint), timesteps
        super().__init__(
            f"interrupted by signal {self.signum} at {timesteps} timesteps; checkpoint "
            f"{checkpoint}; continue with --resume auto"
        )


def checkpoint_info(path: str | Path) -> dict[str, Any]:
    """What a checkpoint (or ``model.zip``) says about itself: ``{"run_id", "algo", "steps"}``
    (``run_id`` None for one written before runs had ids). ``ValueError`` if it is not an
    intact zip (truncated, corrupt: every member's CRC is checked)."""
    import zipfile

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            if bad is not None:
                raise ValueError(f"member {bad!r} is corrupt")
            names = z.namelist()
            if "data" not in names:
                raise ValueError("no 'data' member: not an SB3 model")
            data = json.loads(z.read("data"))
            meta = json.loads(z.read(RUN_MEMBER)) if RUN_MEMBER in names else {}
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} is unreadable: {exc}") from exc
    if not isinstance(meta, dict) or not isinstance(data, dict):
        raise ValueError(f"checkpoint {str(path)!r} is unreadable: not an SB3 model")
    module = str(data.get("policy_class", {}).get("__module__", ""))
    algo = meta.get("algo") or ("sac" if ".sac." in module else "ppo")
    steps = meta.get("steps", data.get("num_timesteps", 0))
    return {"run_id": meta.get("run_id"), "algo": str(algo), "steps": int(steps)}


def _checkpoint_steps(p: Path) -> int:
    try:
        return int(p.stem.split("_")[-2])
    except (IndexError, ValueError):
        return -1


def _existing_run(out: Path) -> TrainConfig | None:
    """The config of the run in ``out`` (None if there is none)."""
    path = out / "config.json"
    if not path.exists():
        return None
    return TrainConfig.load(path)


#: The lock file of a training in its run folder (one writer per folder).
LOCK_NAME = ".training.lock"


def _occupied(out: Path) -> bool:
    return out.exists() and any(p.name != LOCK_NAME for p in out.iterdir())


def _pid_alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take_lock(out: Path) -> Path:
    """Claim ``out`` for this process: a lock file holding its pid and host, made atomically.
    ``RunDirectoryError`` naming the other writer when the folder is in use, or the lock and
    how to clear it when that writer is not running any more (two trainings in one folder
    overwrote each other's checkpoints)."""
    import os
    import socket

    lock = out / LOCK_NAME
    me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        try:
            other = json.loads(lock.read_text())
        except (OSError, ValueError):
            other = {}
        pid, host = other.get("pid"), other.get("host")
        if host == me["host"] and isinstance(pid, int) and not _pid_alive(pid):
            raise RunDirectoryError(
                f"--out {str(out)!r} holds the lock of a training that is not running (pid "
                f"{pid} on {host}): it stopped without cleaning up; delete {str(lock)!r} and run "
                "again"
            ) from None
        raise RunDirectoryError(
            f"--out {str(out)!r} is in use by another training (pid {pid} on {host}); wait for "
            f"it to end or choose another directory (if it is not running, delete {str(lock)!r})"
        ) from None
    with os.fdopen(fd, "w") as fh:
        json.dump(me, fh)
    return lock


def _drop_lock(lock: Path) -> None:
    import os

    try:
        if json.loads(lock.read_text()).get("pid") == os.getpid():
            lock.unlink()
    except (OSError, ValueError):
        pass


#: What a run writes into ``checkpoints/`` (SB3's CheckpointCallback: the model, its
#: normalisation statistics and replay buffer per checkpoint) and into ``tb/`` (TensorBoard's
#: event files): the only files ``--overwrite`` deletes there.
_RUN_CHECKPOINT = re.compile(
    r"(ppo|sac)_(?:(?:vecnormalize|replay_buffer)_)?\d+_steps(?:\.zip|\.json|\.npz|\.pkl)"
)
_RUN_EVENTS = re.compile(r"events\.out\.tfevents\..+")


def _clear_run(out: Path) -> None:
    """``--overwrite``: delete the files of the run in ``out`` (model, statistics, checkpoints,
    TensorBoard event files), by their names; any other file, also inside ``checkpoints/`` and
    ``tb/``, is left alone (a folder is removed only when that leaves it empty)."""
    for name in (
        "model.zip",
        "model.vecnormalize.pkl",
        "model.vecnormalize.json",
        "model.replay_buffer.npz",
        "train_stats.json",
        "config.json",
    ):
        (out / name).unlink(missing_ok=True)
    for sub, pattern in (("checkpoints", _RUN_CHECKPOINT), ("tb", _RUN_EVENTS)):
        root = out / sub
        if not root.is_dir() or root.is_symlink():
            continue
        for p in sorted(root.rglob("*"), reverse=True):  # files before their folders
            if p.is_symlink() or p.is_file():
                if pattern.fullmatch(p.name) and not p.is_symlink():
                    p.unlink()
            elif p.is_dir() and not any(p.iterdir()):
                p.rmdir()
        if not any(root.iterdir()):
            root.rmdir()


def resume_candidates(cfg: TrainConfig, out: Path, run_id: str | None) -> list[Path]:
    """``--resume auto``: the checkpoints of run ``run_id`` in ``out`` (``checkpoints/`` and
    ``model.zip``), newest first. Checkpoints of another run, or written before runs had ids,
    are skipped with a message; unreadable ones are left to the loader (it falls back)."""
    found = [p for p in (out / "checkpoints").glob(f"{cfg.algo}_*_steps.zip")]
    if (out / "model.zip").exists():
        found.append(out / "model.zip")
    keep, foreign = [], []
    for p in found:
        try:
            info = checkpoint_info(p)
        except ValueError:
            keep.append((_checkpoint_steps(p), p))  # corrupt: tried, fails, falls back
            continue
        if run_id is None or info["run_id"] != run_id:
            foreign.append(p)
            continue
        keep.append((info["steps"], p))
    if foreign:
        print(
            f"--resume auto: skipped {len(foreign)} checkpoint(s) of another run (or of no run "
            f"id) in {out}: {', '.join(p.name for p in sorted(foreign)[:4])}"
            + (" ..." if len(foreign) > 4 else "")
            + "; give one with --resume PATH to resume it anyway"
        )
    keep.sort(key=lambda sp: (sp[0], sp[1].name != "model.zip"), reverse=True)
    return [p for _, p in keep]


def _claim_run(cfg: TrainConfig, out: Path, overwrite: bool) -> tuple[str, list[Path]]:
    """Decide which run ``out`` holds after this call and what to resume from.

    A fresh run (no ``--resume``) needs an empty or new ``out`` (or ``--overwrite``, which
    deletes the run already there) and draws a new run id. ``--resume auto`` continues the run
    in ``out`` from its own newest intact checkpoint. ``--resume PATH`` continues the run of
    that checkpoint, which must be the run in ``out`` if there is one.

    Returns:
        ``(run_id, candidates)``: the checkpoints to try, newest first (empty: start fresh).
    """
    import uuid

    existing = _existing_run(out)
    here = existing.run_id if existing is not None else None
    what = (
        f"run {here}"
        if here
        else ("a run of an older version (no run id)" if existing else "files")
    )
    if cfg.resume is None:
        if _occupied(out):
            if existing is None:  # nothing of ours to replace: --overwrite deletes nothing here
                raise RunDirectoryError(
                    f"--out {str(out)!r} holds files but no run (no config.json); choose a new "
                    "or empty directory (--overwrite replaces a run, never other files)"
                )
            if not overwrite:
                raise RunDirectoryError(
                    f"--out {str(out)!r} already holds {what}; continue it with --resume auto, "
                    "replace it with --overwrite (deletes its model, checkpoints and logs), or "
                    "choose a new directory"
                )
            _clear_run(out)
        return uuid.uuid4().hex, []
    if existing is not None:
        _check_resume_settings(cfg, existing, out)
    if cfg.resume == "auto":
        if existing is None:
            if _occupied(out) and not overwrite:
                raise RunDirectoryError(
                    f"--resume auto: --out {str(out)!r} holds files but no run (no config.json); "
                    "choose a new directory or pass --overwrite"
                )
            print(f"--resume auto: no run in {out}; starting a new one")
            return uuid.uuid4().hex, []
        if existing.algo != cfg.algo:
            raise RunDirectoryError(
                f"--resume auto: the run in {str(out)!r} is a {existing.algo} run, not {cfg.algo}"
            )
        if here is None:
            raise RunDirectoryError(
                f"--resume auto: the run in {str(out)!r} has no run id (written by an older "
                "version), so its checkpoints cannot be told from another run's; give the "
                "checkpoint with --resume PATH"
            )
        return here, resume_candidates(cfg, out, here)
    path = Path(cfg.resume)
    if not path.is_file():
        raise FileNotFoundError(f"--resume: no checkpoint file {cfg.resume!r}")
    info = checkpoint_info(path)
    if info["algo"] != cfg.algo:
        raise RunDirectoryError(
            f"--resume {cfg.resume!r} is a {info['algo']} checkpoint; this is --algo {cfg.algo}"
        )
    theirs = info["run_id"]
    if existing is not None and theirs != here and not overwrite:
        raise RunDirectoryError(
            f"--resume {cfg.resume!r} is a checkpoint of "
            + (f"run {theirs}" if theirs else "no run id")
            + f", but --out {str(out)!r} holds {what}; choose a new directory (or --overwrite)"
        )
    if existing is None and _occupied(out) and not overwrite:
        raise RunDirectoryError(
            f"--out {str(out)!r} holds files but no run; choose a new directory or --overwrite"
        )
    return theirs or here or uuid.uuid4().hex, [path]


#: The settings a resume may change (how long, how often to checkpoint, how many threads, the
#: logs); every other setting shapes the run's policy or its data and is the run's own.
RESUMABLE = frozenset({"steps", "checkpoint_every", "threads", "tensorboard", "resume", "out"})


def _check_resume_settings(cfg: TrainConfig, run: TrainConfig, out: Path) -> None:
    """``RunDirectoryError`` naming every setting of a resume (``cfg.resume`` set) that differs
    from the run's in ``out`` and is not :data:`RESUMABLE` (a resume at another residual
    authority continued at it and rewrote the run's config; a new learning rate was written but
    not applied)."""
    if cfg.resume is None:
        return
    mine, theirs = cfg.to_dict(), run.to_dict()
    diff = [
        f"{k} {mine[k]!r} (the run's: {theirs[k]!r})"
        for k in sorted(mine)
        if k not in RESUMABLE and k != "run_id" and mine[k] != theirs[k]
    ]
    if diff:
        raise RunDirectoryError(
            f"--resume: the run in {str(out)!r} was trained with other settings: "
            + "; ".join(diff)
            + f". A resume keeps the run's settings (it may change only {sorted(RESUMABLE)}): "
            "drop those options, or start a new run in another directory"
        )


def resume_settings(given: dict[str, Any], out: Path) -> dict[str, Any]:
    """The settings of a resume from the command line: the run's own (``config.json`` in
    ``out``) with the options the user gave (``given``) on top; the options not given keep
    the run's values instead of taking the defaults. Without a run in ``out``: ``given``."""
    run = _existing_run(out)
    if run is None:
        return dict(given)
    merged = {k: v for k, v in run.to_dict().items() if k != "run_id"}
    merged.update(given)
    return merged


def _stamp(path: Path, meta: dict[str, Any]) -> None:
    """Add the run's identity to a saved model zip (SB3 ignores members it does not know)."""
    import zipfile

    with zipfile.ZipFile(path, "a") as z:
        z.writestr(RUN_MEMBER, json.dumps(meta))


def save_model(model, path: Path, meta: dict[str, Any] | None = None) -> Path:
    """``model.save`` atomically (SB3 writes the zip in place), stamped with ``meta``."""
    import os

    tmp = path.with_name(f".{path.stem}.tmp.zip")
    model.save(tmp)
    if meta is not None:
        _stamp(tmp, {**meta, "steps": int(model.num_timesteps)})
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


def _companion(ck: Path, algo: str, kind: str) -> Path | None:
    """The ``{algo}_{kind}_{steps}_steps`` file beside checkpoint ``ck`` (``model.{kind}``
    beside ``model.zip``): the pickle-free ``.json``/``.npz`` of this version, else the
    ``.pkl`` of an older one; None if there is neither."""
    if ck.name == "model.zip":
        stem = ck.with_name(f"model.{kind}")
    else:
        stem = ck.with_name(ck.stem.replace(f"{algo}_", f"{algo}_{kind}_", 1))
    new = ".json" if kind == "vecnormalize" else ".npz"
    for suffix in (new, ".pkl"):
        cand = stem.with_name(stem.name + suffix)
        if cand.exists():
            return cand
    return None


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
                stats = _companion(ck, cfg.algo, "vecnormalize")
                if stats is None:
                    raise ValueError("its reward-normalisation statistics are missing")
                use_env = load_vecnormalize(stats, env.venv, allow_pickle=allow_pickle)
            model = load_sb3(
                ck, algo=cfg.algo, env=use_env, allow_pickle=allow_pickle, training=True,
                train_freq=cfg.train_freq, tensorboard_log=tb,
            )  # fmt: skip
            if cfg.algo == "sac":
                buf = _companion(ck, cfg.algo, "replay_buffer")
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
        RunDirectoryError: ``cfg.out`` holds another run, or another training is using it.
        TrainingInterrupted: SIGINT or SIGTERM stopped it (a checkpoint was saved first).
    """
    set_threads(cfg.threads)

    out = Path(cfg.out)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    lock = _take_lock(out)
    try:
        return _train_locked(cfg, out, progress, overwrite, allow_pickle)
    finally:
        _drop_lock(lock)
        if made and not any(out.iterdir()):
            out.rmdir()  # refused before anything was written: leave no empty folder


def _train_locked(
    cfg: TrainConfig, out: Path, progress: bool, overwrite: bool, allow_pickle: bool
) -> Path:
    """:func:`train` once this process holds ``out``'s lock."""
    from stable_baselines3.common.callbacks import CallbackList

    had_run = (out / "config.json").is_file()
    run_id, candidates = _claim_run(cfg, out, overwrite)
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
