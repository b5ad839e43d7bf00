"""Thread policy of the compiled kernels, and the one line that says when they compile.

**No threading layer.** The simulation's compiled body (:func:`auv_formation_env.kernel.
step_formation`) steps one formation; its driver (:func:`auv_formation_env.kernel._kernel`) runs
it over formations, serially, without holding the GIL. A batch runs on :func:`threads_for`
``(B)`` threads: below :data:`PARALLEL_FROM` formations the calling thread runs the whole batch
(nothing is handed off); for a larger batch the calling thread and this module's worker threads
(plain Python threads) call the same driver at once, each taking the next run of formations from a
shared atomic counter, so a thread that the OS deschedules holds back one run at most.
No numba parallel region ever runs, so:

- a process that stepped any batch forks safely (GNU OpenMP, numba's default layer on Linux,
  aborts a child forked after a parallel region; Gymnasium's ``AsyncVectorEnv``, SB3's
  ``SubprocVecEnv`` and SuperSuit fork); worker threads do not survive a fork, and a child
  starts its own when it first needs them;
- every formation runs the same machine code whichever thread takes it: the same seed gives the
  same bits alone, in any batch, on any number of threads;
- the process's threading layer, OpenMP thread count and torch's threads are never touched.

**Thread count.** Every thread numba allows (``NUMBA_NUM_THREADS``, the number of cores by
default), capped by :func:`set_num_threads`.

**Thread safety.** Kernel calls on different simulations may run from several Python threads at
once (they share no state). :func:`kernel_lock` is kept for code that wants to serialise its own
calls.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numba
import numpy as np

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

#: Smallest batch (formations) that is split over more than one thread; a smaller batch gains
#: less from a second thread than the hand-off costs (measured: docs' performance page).
PARALLEL_FROM = 4

#: Runs of formations per thread a split batch is taken in (a thread that the OS deschedules
#: holds back one run at most; the others take the rest).
CHUNKS_PER_THREAD = 4

_user_cap: int | None = None
_lock = threading.RLock()


def use_fast_layer() -> bool:
    """Kept for compatibility: the kernels use no threading layer any more (module docstring),
    so there is nothing to switch. Returns ``False``."""
    return False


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
    """A process-wide lock for callers that want to serialise their kernel calls (the kernels
    themselves need none)."""
    return _lock


@contextmanager
def kernel_threads(batch: int) -> Iterator[int]:
    """Kept for compatibility: yields :func:`threads_for` ``(batch)``; nothing to set up."""
    yield threads_for(batch)


#: What a cold compile of each kernel usually takes (measured, docs' performance page).
COMPILE_HINT = {
    "simulation": "about a minute on 2 cores",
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


class _Workers:
    """The worker threads of split batches: created on first use, again after a fork (threads
    do not survive one) or when more are needed."""

    def __init__(self) -> None:
        self._pool: ThreadPoolExecutor | None = None
        self._size = 0
        self._pid = -1
        self._guard = threading.Lock()

    def get(self, n: int) -> ThreadPoolExecutor:
        with self._guard:
            if self._pool is None or self._pid != os.getpid() or self._size < n:
                if self._pool is not None and self._pid == os.getpid():
                    self._pool.shutdown(wait=False)  # too few threads: its idle ones end
                self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="auv-kernel")
                self._size, self._pid = n, os.getpid()
            return self._pool

    def forget(self) -> None:
        """In a forked child: the parent's threads are gone; start new ones on next use."""
        self._pool, self._size, self._pid = None, 0, -1


_workers = _Workers()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_workers.forget)


def call_kernel(driver, args: tuple, n_b: int, batch: int) -> None:
    """Run ``driver(*args, counter, n_b, chunk)`` (compiled beforehand, see
    ``kernel._body_address``, which announces the compile) over the formations ``0 .. n_b - 1``
    (``batch`` of them active) under the thread policy (module docstring): on the calling
    thread alone, or on it and ``threads_for(batch) - 1`` worker threads at once, each taking
    the next run of ``chunk`` formations from the shared ``counter`` until none is left (runs of
    neighbouring formations: threads do not write the same cache lines)."""
    counter = np.zeros(1, dtype=np.int64)
    n = min(threads_for(batch), n_b)
    if n <= 1:
        driver(*args, counter, n_b, n_b)
        return
    chunk = max(1, n_b // (CHUNKS_PER_THREAD * n))
    pool = _workers.get(n - 1)
    futures = [pool.submit(driver, *args, counter, n_b, chunk) for _ in range(n - 1)]
    driver(*args, counter, n_b, chunk)
    for f in futures:
        f.result()
