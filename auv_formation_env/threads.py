"""Thread policy of the compiled kernels, and the one line that says when they compile.

**Threading layer.** On import, unless the user chose one (``NUMBA_THREADING_LAYER`` in the
environment, or ``numba.config.THREADING_LAYER`` set before), numba's ``workqueue`` layer is
selected. numba's default on Linux is GNU OpenMP, and a process that has run one parallel
region with it aborts on ``fork()`` ("fork() called from a process already using GNU OpenMP"),
which breaks every fork-based vector env (Gymnasium's ``AsyncVectorEnv``, SB3's
``SubprocVecEnv``, SuperSuit). ``workqueue`` is fork-safe and ships with numba; TBB, numba's
other fork-safe layer, needs the ``tbb`` package (the PyPI wheel does not load with numba
0.68). The measurements behind the choice are in the docs' performance page.

**Thread count.** A kernel call over ``B`` formations runs on
:func:`threads_for` ``(B)`` threads: one thread (no hand-off to a worker, nothing to wait for
when the other cores are busy) below :data:`PARALLEL_FROM` formations, otherwise every thread
numba allows, capped by :func:`set_num_threads`. numba's own limit (``NUMBA_NUM_THREADS``, the
number of cores by default) is respected. torch's thread count is never touched.

**torch's threads.** numba's GNU OpenMP layer sets the calling thread's OpenMP thread count
(the ``omp_set_num_threads`` value, which torch's CPU kernels read as well) to numba's count at
every parallel launch, so on ``omp`` a kernel call would leave torch on numba's thread count
(checked: ``torch.set_num_threads(1)``, one kernel call, ``torch.get_num_threads()`` gave 2).
:func:`call_kernel` restores the calling thread's OpenMP count after each call on ``omp``.

**Thread safety.** numba's ``workqueue`` layer aborts the process when two Python threads launch
parallel regions at once; :func:`kernel_lock` serialises the kernel calls of a process, so envs
stepped from several Python threads are safe (they take turns).
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numba

__all__ = [
    "PARALLEL_FROM",
    "threads_for",
    "set_num_threads",
    "get_num_threads",
    "kernel_threads",
    "kernel_lock",
    "announce_compile",
    "use_fast_layer",
]

#: The default layer (see the module docstring).
DEFAULT_LAYER = "workqueue"

#: Smallest batch (formations) that runs on more than one thread; smaller batches cannot gain
#: from a hand-off to worker threads (measured: docs' performance page).
PARALLEL_FROM = 4

_user_cap: int | None = None
_lock = threading.RLock()


def _choose_layer() -> None:
    """Select :data:`DEFAULT_LAYER` unless the user chose a layer or numba already launched."""
    if "NUMBA_THREADING_LAYER" in os.environ:
        return
    if numba.config.THREADING_LAYER != "default":
        return
    from numba.np.ufunc import parallel

    if getattr(parallel, "_is_initialized", False):
        return  # too late to change: numba's threads run already
    global _we_chose
    numba.config.THREADING_LAYER = DEFAULT_LAYER
    _we_chose = True


_we_chose = False


_choose_layer()

#: The layer for processes that never fork after running a kernel (see :func:`use_fast_layer`).
FAST_LAYER = "omp"


def use_fast_layer() -> bool:
    """Switch to GNU OpenMP (:data:`FAST_LAYER`) for a process that will not fork after running
    a kernel, unless the user chose a layer or numba's threads already run. Returns whether the
    switch was made.

    Measured on this project's 2-core VM (docs' performance page): with ``omp`` the SB3 vec env
    of 32 formations steps 955 times/s against 666 with ``workqueue``, and a one-formation
    ParallelEnv 5,131 against 3,804 calls/s. The package's own commands that never fork
    (``train``, ``evaluate``, ``benchmark``, ``reproduce``, ``simulate``, ``faults``, ``bench``)
    call it; a user's script that does not fork can set ``NUMBA_THREADING_LAYER=omp``.
    """
    if "NUMBA_THREADING_LAYER" in os.environ:
        return False
    if numba.config.THREADING_LAYER not in ("default", DEFAULT_LAYER) or not _we_chose:
        return False
    from numba.np.ufunc import parallel

    if getattr(parallel, "_is_initialized", False):
        return False
    numba.config.THREADING_LAYER = FAST_LAYER
    return True


def set_num_threads(n: int | None) -> None:
    """Cap the threads of this library's kernels at ``n`` (``None``: numba's limit).

    Args:
        n: an integer from 1 to ``numba.config.NUMBA_NUM_THREADS`` (the cores, or the
            ``NUMBA_NUM_THREADS`` environment variable), or ``None`` to lift the cap.
    """
    global _user_cap
    if n is None:
        _user_cap = None
        return
    limit = numba.config.NUMBA_NUM_THREADS
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= limit:
        raise ValueError(
            f"num_threads must be an integer from 1 to {limit} (NUMBA_NUM_THREADS), got {n!r}"
        )
    _user_cap = n


def get_num_threads() -> int:
    """Largest number of threads a kernel call of this library may use."""
    limit = numba.config.NUMBA_NUM_THREADS
    return limit if _user_cap is None else min(_user_cap, limit)


def threads_for(batch: int) -> int:
    """Threads for a kernel call over ``batch`` formations (module docstring)."""
    if batch < PARALLEL_FROM:
        return 1
    return max(1, min(get_num_threads(), batch))


def kernel_lock() -> threading.RLock:
    """The process-wide lock around kernel calls (module docstring)."""
    return _lock


@contextmanager
def kernel_threads(batch: int) -> Iterator[None]:
    """Run the body (one kernel call) on :func:`threads_for` ``(batch)`` threads, holding
    :func:`kernel_lock`; numba's thread count of the calling thread is restored afterwards."""
    n = threads_for(batch)
    with _lock:
        old = numba.get_num_threads()
        if n != old:
            numba.set_num_threads(n)
        try:
            yield
        finally:
            if n != old:
                numba.set_num_threads(old)


#: What a cold compile of each kernel usually takes (measured, docs' performance page).
COMPILE_HINT = {
    "simulation": "about 2-3 min on 2 cores",
    "observation": "about 10-20 s",
}


def _in_cache(dispatcher, args: tuple) -> bool:
    """Whether numba's on-disk cache holds ``dispatcher``'s code for ``args`` (without loading
    it). Unknown (an internal API moved): ``True``, so nothing is printed."""
    try:
        cache = dispatcher._cache
        if type(cache).__name__ == "NullCache":
            return False  # caching off: every process compiles
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
        key = cache._index_key(sig, dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - a probe of numba internals must never break a run
        return True


def announce_compile(dispatcher, args: tuple, what: str) -> None:
    """Print one line to stderr when ``dispatcher`` is about to compile for ``args`` (not when
    it is in memory or loads from numba's cache), and one when it is done."""
    if dispatcher.overloads or _in_cache(dispatcher, args):
        return
    hint = COMPILE_HINT.get(what, "a while")
    print(
        f"auv-formation-env: compiling the {what} kernel (first use on this machine, or the "
        f"package changed; {hint}; cached afterwards; `auv-formation compile` does it ahead)",
        file=sys.stderr,
        flush=True,
    )
    _announced[what] = time.perf_counter()


_announced: dict[str, float] = {}


def announce_done(what: str) -> None:
    """Print how long the compile announced by :func:`announce_compile` took."""
    t0 = _announced.pop(what, None)
    if t0 is not None:
        print(
            f"auv-formation-env: {what} kernel compiled in {time.perf_counter() - t0:.0f} s",
            file=sys.stderr,
            flush=True,
        )


def _omp_layer_expected() -> bool:
    """Whether this process's parallel kernels run (or will run) on GNU OpenMP."""
    from numba.np.ufunc import parallel

    if getattr(parallel, "_is_initialized", False):
        try:
            return numba.threading_layer() == "omp"
        except ValueError:  # numba's threads not launched after all
            return False
    return numba.config.THREADING_LAYER == "omp"


_gomp_funcs: list = []


def _gomp():
    """``(omp_get_max_threads, omp_set_num_threads)`` of the GNU OpenMP that numba's ``omp``
    layer's calls go to (the process's global scope first, as the dynamic linker binds them,
    then the layer's own library), or ``None`` when the layer is not ``omp`` or the lookup
    fails."""
    if not _omp_layer_expected():
        return None
    if not _gomp_funcs:
        try:
            from numba.np.ufunc import omppool

            # the dynamic linker binds the layer's OpenMP calls to the process's global scope
            # first (where torch puts its own GNU OpenMP), then to the layer's own dependencies
            try:
                lib = ctypes.CDLL(None)
                get, put = lib.omp_get_max_threads, lib.omp_set_num_threads
            except AttributeError:
                lib = ctypes.CDLL(omppool.__file__)
                get, put = lib.omp_get_max_threads, lib.omp_set_num_threads
            get.restype, get.argtypes = ctypes.c_int, []
            put.restype, put.argtypes = None, [ctypes.c_int]
            _gomp_funcs.append((get, put))
        except (ImportError, OSError, AttributeError):  # no omp layer in this numba build
            _gomp_funcs.append(None)
    return _gomp_funcs[0]


def call_kernel(dispatcher, args: tuple, batch: int, what: str) -> object:
    """Call ``dispatcher(*args)`` for ``batch`` formations under the thread policy, announcing a
    compile, and leave the calling thread's OpenMP thread count (torch's, module docstring) as
    it was. Returns the dispatcher's result."""
    if not dispatcher.overloads:
        announce_compile(dispatcher, args, what)
    gomp = _gomp()
    with _lock:  # reentrant: kernel_threads takes it again
        before = gomp[0]() if gomp else None
        try:
            with kernel_threads(batch):
                out = dispatcher(*args)
        finally:
            if before is not None:
                gomp[1](before)
    if _announced:
        announce_done(what)
    return out
