"""Digests of everything a cached result depends on (evaluate's "done" check, benchmark cells).

A cached result is reused only when its key is equal: the scenario's content (a file's bytes,
a built-in's shipped text, a generated scenario's TOML), the policy (a controller's name, or a
learned policy's file bytes and the training ``config.json`` that fixes its residual authority
and control period), the episodes, seeds, horizon and randomisation, and the code: the package
version and a digest of every source file of ``auv_formation_env`` and ``baselines`` (an
edited install recomputes).
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path
from typing import Any

__all__ = [
    "sha256_file",
    "code_digest",
    "scenario_digest",
    "policy_digest",
    "controller_digest",
    "key_digest",
]


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a regular file's bytes (read in 1 MiB blocks). ``ValueError`` naming the
    file and what it is when it is not a regular file after symlinks (a FIFO or a device such
    as ``/dev/zero`` would block or never end): checked before any byte is read."""
    import os
    import stat

    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = (
                "a FIFO"
                if stat.S_ISFIFO(mode)
                else "a device"
                if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a directory"
                if stat.S_ISDIR(mode)
                else "not a regular file"
            )
            raise ValueError(f"{str(path)!r} is {kind}; only regular files are read")
        h = hashlib.sha256()
        with os.fdopen(fd, "rb", closefd=False) as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        return h.hexdigest()
    finally:
        os.close(fd)


def _tree_digest(root: Path, patterns: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    files = sorted({p for pat in patterns for p in root.rglob(pat) if p.is_file()})
    for p in files:
        if "__pycache__" in p.parts:
            continue
        h.update(str(p.relative_to(root)).encode() + b"\0")
        h.update(sha256_file(p).encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """The package version and a digest of every source file (``.py``, shipped ``.toml``) of
    ``auv_formation_env`` and ``baselines`` (computed once per process)."""
    import auv_formation_env

    h = hashlib.sha256(auv_formation_env.__version__.encode())
    for pkg in (Path(auv_formation_env.__file__).parent, Path(__file__).parent):
        h.update(_tree_digest(pkg, ("*.py", "*.toml")).encode())
    return f"{auv_formation_env.__version__}+{h.hexdigest()[:16]}"


def scenario_digest(scenario: Any) -> str:
    """Digest of a scenario as ``evaluate`` resolves it: a built-in name (its shipped text), a
    TOML path (its bytes), ``"randomized"`` (the training distribution), or a
    :class:`~auv_formation_env.scenario.Scenario` (its TOML, or its repr when it holds Python
    functions)."""
    from auv_formation_env.scenario import BUILTIN, Scenario, ScenarioError, builtin_text

    if isinstance(scenario, Scenario):
        try:
            text = scenario.to_toml()
        except ScenarioError:
            text = repr(scenario)
        return hashlib.sha256(text.encode()).hexdigest()
    name = str(scenario)
    if isinstance(scenario, str) and name in BUILTIN:
        return hashlib.sha256(("builtin:" + builtin_text(name)).encode()).hexdigest()
    if isinstance(scenario, str) and name == "randomized":
        from .train import train_distribution

        return hashlib.sha256(("randomized:" + repr(train_distribution())).encode()).hexdigest()
    path = Path(scenario)
    if path.is_file():
        return sha256_file(path)
    return hashlib.sha256(("unresolved:" + name).encode()).hexdigest()


def policy_digest(policy: str, config: Path | None = None) -> dict[str, Any]:
    """What a policy's results depend on: a controller's name; for a learned policy the digest
    of its file (every file of an RLlib checkpoint directory) and of the training config that
    sets its residual authority and control period (``config``; None when there is none)."""
    path = Path(policy)
    if not path.exists():
        return {"name": str(policy)}
    if path.is_dir():
        digest = _tree_digest(path, ("*",))
    else:
        digest = sha256_file(path)
    return {
        "name": str(policy),
        "sha256": digest,
        "config_sha256": None if config is None else sha256_file(config),
    }


def controller_digest(spec: str, args: str | Path | dict | None = None) -> dict[str, Any]:
    """What a Python controller's results depend on: its ``package.module:Class``, the bytes of
    the module's source file (found without importing it, or None when it has none) and of its
    constructor arguments (a file's bytes, or a dict's canonical JSON)."""
    import importlib.util

    from auv_formation_env.controller_api import search_current_folder

    search_current_folder()  # where the command lines look for the module first
    try:
        found = importlib.util.find_spec(spec.split(":")[0])
    except (ImportError, ValueError):
        found = None
    origin = getattr(found, "origin", None)
    source = sha256_file(origin) if origin and Path(origin).is_file() else None
    if args is None:
        args_digest = None
    elif isinstance(args, dict):
        args_digest = hashlib.sha256(json.dumps(args, sort_keys=True).encode()).hexdigest()
    else:
        args_digest = sha256_file(args)
    return {"controller": spec, "source_sha256": source, "args_sha256": args_digest}


def key_digest(key: dict[str, Any]) -> str:
    """Hex SHA-256 of a key's canonical JSON."""
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
