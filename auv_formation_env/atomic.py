"""Atomic file writes: write a temporary file in the same directory, then rename it over the
target, so an interrupted run never leaves a truncated results file; and output *sets*
(:class:`OutputSet`): the files of one run appear in the output directory together, with a
``manifest.json`` written last, or not at all."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "write_text",
    "write_bytes",
    "replace_from",
    "save_figure",
    "write_csv",
    "OutputSet",
    "MANIFEST",
    "read_manifest",
    "umask",
]

#: The file that marks an output set complete (written last, atomically).
MANIFEST = "manifest.json"


def umask() -> int:
    """The process's file-mode creation mask (read without changing it where the OS allows)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)  # elsewhere: set and restore (not atomic with respect to threads)
    os.umask(old)
    return old


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (same-directory temporary file + ``os.replace``).
    The file gets the mode a plain ``open`` would give it (``0o666`` less the umask), not
    ``mkstemp``'s 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def replace_from(tmp: str | Path, path: str | Path) -> Path:
    """Move a finished temporary file over ``path`` (atomic on one filesystem)."""
    os.replace(tmp, path)
    return Path(path)


def save_figure(fig, path: str | Path, dpi: int = 100) -> Path:
    """``fig.savefig`` to ``path`` (PNG) atomically."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return write_bytes(path, buf.getvalue())


def write_csv(path: str | Path, header: list[str], rows: list[list]) -> Path:
    """A CSV file (header + rows) written atomically."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return write_text(path, buf.getvalue())


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _plain(name: object) -> bool:
    """A plain file name: a non-empty string with no path separator, not ``.``, ``..`` or the
    manifest's own name."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..", MANIFEST)
        and "/" not in name
        and "\\" not in name
        and "\0" not in name
    )


def read_manifest(out: str | Path, verify: bool = False) -> dict[str, Any] | None:
    """The manifest of the complete output set in ``out``, or None when there is none (no set,
    an interrupted one, or a manifest that is not one). With ``verify``, also None when a
    listed file is missing or its content differs from the manifest's digest."""
    path = Path(out) / MANIFEST
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(doc, dict) and doc.get("complete") is True):
        return None
    files = doc.get("files")
    if not isinstance(files, dict):
        return None
    if not all(_plain(name) for name in files):
        return None  # not a manifest of ours
    if verify:
        for name, digest in files.items():
            f = Path(out) / str(name)
            if not f.is_file() or _sha256(f) != digest:
                return None
    return doc


class OutputSet:
    """The files of one run, written into a staging directory inside ``out`` and moved into
    ``out`` together by :meth:`commit`, which writes ``manifest.json`` (names and SHA-256 of
    the files) last.

    Guarantees: until :meth:`commit`, ``out`` is untouched (an interrupted or failed run leaves
    the previous set as it was; the staging directory is removed, except after SIGKILL); at
    commit, the files of the previous set that the new set does not have are deleted (only
    those its manifest lists by plain name with the content it recorded: never a file a user
    made or changed, never anything outside ``out``), so old and new files are never mixed; a
    set is complete when ``manifest.json`` is there (:func:`read_manifest`), and a reader that
    finds none must not trust the files. Files in ``out`` that belong to no set are left alone.
    Creating the set checks at once that ``out`` is writable.

    Args:
        out: the output directory (created if needed).
        command: what wrote the set (recorded in the manifest).
        legacy: kept for compatibility; file-name patterns of outputs written before
            manifests existed, which are no longer deleted (a user's file may match them).
    """

    def __init__(self, out: str | Path, command: str, legacy: Sequence[str] = ()) -> None:
        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise NotADirectoryError(f"--out {str(self.out)!r} is a file, not a directory")
        self.out.mkdir(parents=True, exist_ok=True)
        self.staging = Path(tempfile.mkdtemp(prefix=".incomplete-", dir=self.out))
        self.command = command
        self.legacy = tuple(legacy)
        self.committed = False

    def path(self, name: str) -> Path:
        """Where to write the set's file ``name`` (a plain file name) before the commit."""
        if not name or "/" in name or name in (".", "..", MANIFEST):
            raise ValueError(f"an output file name, got {name!r}")
        return self.staging / name

    def commit(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """Move the staged files into ``out`` and write the manifest; returns it."""
        from . import __version__

        names = sorted(p.name for p in self.staging.iterdir() if p.is_file())
        digests = {name: _sha256(self.staging / name) for name in names}
        old = read_manifest(self.out) or {}
        manifest = self.out / MANIFEST
        manifest.unlink(missing_ok=True)  # from here until the end, the set is incomplete
        for name in sorted(self._ours(old) - set(names)):
            (self.out / name).unlink(missing_ok=True)
        for name in names:
            os.replace(self.staging / name, self.out / name)
        self.staging.rmdir()
        doc = {
            "complete": True,
            "command": self.command,
            "version": __version__,
            "files": digests,
            **(extra or {}),
        }
        write_text(manifest, json.dumps(doc, indent=1, allow_nan=False) + "\n")
        self.committed = True
        return doc

    def _ours(self, old: dict[str, Any]) -> set[str]:
        """The files of the previous set that this program wrote and nobody changed since: plain
        names (no separator, no ``..``, not absolute) of regular files in ``out`` whose content
        is the digest the old manifest recorded. A crafted or hand-edited manifest cannot make a
        commit delete anything else."""
        files = old.get("files", {})
        out = set()
        for name, digest in files.items() if isinstance(files, dict) else ():
            if not _plain(name) or not isinstance(digest, str):
                continue
            f = self.out / name
            if f.is_symlink() or not f.is_file():
                continue
            try:
                if _sha256(f) == digest:
                    out.add(name)
            except OSError:
                continue
        return out

    def abort(self) -> None:
        """Drop the staged files (``out`` stays as it was)."""
        shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:
            self.abort()
