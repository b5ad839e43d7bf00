"""Atomic file writes: write a temporary file in the same directory, then rename it over the
target, so an interrupted run never leaves a truncated results file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["write_text", "write_bytes", "replace_from", "save_figure", "write_csv"]


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (same-directory temporary file + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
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
