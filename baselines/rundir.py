"""A training run's directory: who owns it, what it holds, and what a resume continues from.

A run owns its ``out`` directory (:func:`baselines.train.train`): ``config.json`` and every
checkpoint carry its run id (the zip member :data:`RUN_MEMBER`, read by
:func:`checkpoint_info`); one training at a time writes into it (the lock file
:data:`LOCK_NAME`, :func:`take_lock`); :func:`claim_run` decides whether a run starts afresh,
replaces the run there (``--overwrite``, which deletes only that run's files) or continues it
(``--resume``, from :func:`resume_candidates`), and a resume keeps the run's settings but the
:data:`RESUMABLE` ones (:func:`resume_settings`). Checkpoints are
``checkpoints/{algo}_{steps}_steps.zip`` with their statistics and replay buffer beside them
(:func:`companion_file`).
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

from .config import TrainConfig

__all__ = [
    "RUN_MEMBER",
    "LOCK_NAME",
    "RESUMABLE",
    "RunDirectoryError",
    "checkpoint_info",
    "checkpoint_steps",
    "existing_run",
    "take_lock",
    "drop_lock",
    "resume_candidates",
    "claim_run",
    "resume_settings",
    "stamp_run",
    "companion_file",
]

#: The member of every checkpoint (and of ``model.zip``) naming the run that wrote it.
RUN_MEMBER = "auv_formation_run.json"


class RunDirectoryError(ValueError):
    """``--out`` holds another run, or a checkpoint belongs to another run."""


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


def checkpoint_steps(p: Path) -> int:
    """The step count in a checkpoint's name (``ppo_512_steps.zip``: 512); -1 if it has none."""
    try:
        return int(p.stem.split("_")[-2])
    except (IndexError, ValueError):
        return -1


def existing_run(out: Path) -> TrainConfig | None:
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


def take_lock(out: Path) -> Path:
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


def drop_lock(lock: Path) -> None:
    """Remove the lock file :func:`take_lock` made, if this process still holds it."""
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
            keep.append((checkpoint_steps(p), p))  # corrupt: tried, fails, falls back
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


def claim_run(cfg: TrainConfig, out: Path, overwrite: bool) -> tuple[str, list[Path]]:
    """Decide which run ``out`` holds after this call and what to resume from.

    A fresh run (no ``--resume``) needs an empty or new ``out`` (or ``--overwrite``, which
    deletes the run already there) and draws a new run id. ``--resume auto`` continues the run
    in ``out`` from its own newest intact checkpoint. ``--resume PATH`` continues the run of
    that checkpoint, which must be the run in ``out`` if there is one.

    Returns:
        ``(run_id, candidates)``: the checkpoints to try, newest first (empty: start fresh).
    """
    import uuid

    existing = existing_run(out)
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
    run = existing_run(out)
    if run is None:
        return dict(given)
    merged = {k: v for k, v in run.to_dict().items() if k != "run_id"}
    merged.update(given)
    return merged


def stamp_run(path: Path, meta: dict[str, Any]) -> None:
    """Add the run's identity to a saved model zip (SB3 ignores members it does not know)."""
    import zipfile

    with zipfile.ZipFile(path, "a") as z:
        z.writestr(RUN_MEMBER, json.dumps(meta))


def companion_file(ck: Path, algo: str, kind: str) -> Path | None:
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
