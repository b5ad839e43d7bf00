"""Shared test hooks.

Markers for the slow families, set here by module (and for the fresh-cache test by name), so
that a contributor can run the fast suite:
``pytest -m "not slow and not compile and not docs and not rl and not long"`` (a given ``-m``
replaces ``pyproject.toml``'s ``-m "not slow"``; ``long`` is set on the tests themselves).
CI runs everything. ``compile``: compiles the kernels from an empty cache in a subprocess;
``docs``: builds or executes the documentation; ``rl``: needs an RL extra (SB3,
Ray/RLlib, TorchRL).

The cross-process determinism test compiles the kernel from scratch in a subprocess (an empty
numba cache), which takes minutes on a slow machine. It is started as soon as collection ends,
so that its compile overlaps the rest of the suite, and is stopped at the end of the session if
still running.
"""

from __future__ import annotations

import shutil
import tempfile

FRESH_TEST = "test_same_seed_same_bits_across_processes_and_caches"

#: Test modules per slow family (see the module docstring).
FAMILIES = {
    "compile": ("test_cache",),
    "docs": ("test_docs", "test_examples"),
    "rl": (
        "test_baselines",
        "test_benchmarl",
        "test_benchmark_seeds",
        "test_ray",
        "test_stats",
        "test_torchrl",
        "test_torchrl_env",
    ),
}


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        for family, modules in FAMILIES.items():
            if module in modules:
                item.add_marker(getattr(pytest.mark, family))
        if item.name == FRESH_TEST:
            item.add_marker(pytest.mark.compile)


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
