"""Where numba caches this package's compiled kernels: a directory keyed by the sources.

numba's own cache sits beside each source file (``__pycache__``) and is keyed by that one file,
so a kernel kept the old code of a function it had inlined from another module after that
module was edited (numba issues #1833, #9483), and an installed package had its directory
written into. This module gives every compiled function of the package one cache directory
per *digest of all the package's compiled sources* (every module of the package that defines a
numba function), so any edit to any of them starts a new, empty directory and recompiles:

- ``$NUMBA_CACHE_DIR/auv_formation_env/<digest>`` when the user set ``NUMBA_CACHE_DIR``;
- else ``$XDG_CACHE_HOME/auv-formation-env/numba/<digest>`` (``~/.cache/...`` by default);
- else, when that cannot be written, the same under the system's temporary directory.

Only this package's functions are affected; numba's locators serve every other package as
before. :func:`cache_dir` tells where the kernels of this installation go.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from numba.core import caching

__all__ = ["cache_dir", "source_digest"]

_PACKAGE = Path(__file__).resolve().parent


#: Modules without a numba function whose integer constants the compiled code freezes (the
#: layouts of the packed rows and counters): an edit there must recompile too.
_CONSTANT_SOURCES = ("layout.py",)


def _compiled_sources() -> list[Path]:
    """The package's modules that define numba functions, and the :data:`_CONSTANT_SOURCES`
    (read as text, never imported)."""
    out = []
    for path in sorted(_PACKAGE.glob("*.py")):
        text = path.read_text(encoding="utf-8")
        if "njit" in text or "intrinsic" in text or path.name in _CONSTANT_SOURCES:
            out.append(path)
    return out


def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of the names and contents of the compiled sources."""
    h = hashlib.sha256()
    for path in _compiled_sources():
        h.update(path.name.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


_DIGEST = source_digest()


def _roots() -> list[Path]:
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return [Path(user) / "auv_formation_env"]
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return [
        Path(xdg) / "auv-formation-env" / "numba",
        Path(tempfile.gettempdir()) / f"auv-formation-env-{uid}" / "numba",
    ]


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _choose() -> Path | None:
    for root in _roots():
        path = root / _DIGEST
        if _writable(path):
            return path
    return None


_DIR = _choose()


def cache_dir() -> Path | None:
    """The directory of this installation's compiled kernels (``None``: none could be written,
    and numba's own locators are used)."""
    return _DIR


class _PackageLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
    """numba cache locator for this package's functions (module docstring)."""

    def __init__(self, py_func, py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(_DIR)

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return _DIGEST  # every compiled source at once, not the one file

    @classmethod
    def from_function(cls, py_func, py_file):
        if _DIR is None:
            return None
        try:
            inside = Path(py_file).resolve().parent == _PACKAGE
        except OSError:
            return None
        return cls(py_func, py_file) if inside else None


# numba 0.68 names it CacheImpl, earlier releases _CacheImpl
_IMPL = getattr(caching, "CacheImpl", None) or caching._CacheImpl
if _PackageLocator not in _IMPL._locator_classes:
    _IMPL._locator_classes.insert(0, _PackageLocator)


# A cache entry that cannot be read (a truncated or corrupt file: a disk that filled up, a
# process killed while numba wrote it) is a cache miss for this package's functions: numba
# compiles again and overwrites it, and one line says so. numba's own behaviour (every later run
# fails with the unpickling error, never recovering) is kept for every other package.
_load_overload = caching.Cache.load_overload


def _load_or_rebuild(self, sig, target_context):
    try:
        return _load_overload(self, sig, target_context)
    except Exception as exc:  # noqa: BLE001 - any unreadable entry of ours is rebuilt
        if not isinstance(getattr(self._impl, "locator", None), _PackageLocator):
            raise
        import sys

        print(
            f"auv-formation-env: a cached kernel in {self._cache_path} could not be read "
            f"({type(exc).__name__}); compiling it again",
            file=sys.stderr,
            flush=True,
        )
        return None


if getattr(caching.Cache.load_overload, "__name__", "") != "_load_or_rebuild":
    caching.Cache.load_overload = _load_or_rebuild
