"""Shared test hooks.

The cross-process determinism test compiles the kernel from scratch in a subprocess (an empty
numba cache), which takes minutes on a slow machine. It is started as soon as collection ends,
so that its compile overlaps the rest of the suite, and is stopped at the end of the session if
still running.
"""

from __future__ import annotations

import shutil
import tempfile

FRESH_TEST = "test_same_seed_same_bits_across_processes_and_caches"


def pytest_collection_finish(session):
    items = [it for it in session.items if it.name == FRESH_TEST]
    if not items or session.config.option.collectonly:
        return
    cache_dir = tempfile.mkdtemp(prefix="auv-fresh-numba-cache-")
    session.config.fresh_digest = (items[0].module.start_fresh_digest(cache_dir), cache_dir)


def pytest_sessionfinish(session):
    fresh = getattr(session.config, "fresh_digest", None)
    if fresh is None:
        return
    proc, cache_dir = fresh
    if proc.poll() is None:
        proc.kill()
        proc.communicate()
    shutil.rmtree(cache_dir, ignore_errors=True)
