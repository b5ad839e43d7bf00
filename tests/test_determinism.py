"""Bit-identical results across runs and processes, with and without the numba cache."""

from __future__ import annotations

import os
import subprocess
import sys

SNIPPET = r"""
import hashlib, numpy as np
from auv_formation_env.env_core import FormationCore, RandomizeSpec
def digest():
    core = FormationCore(num_envs=3, randomize=RandomizeSpec(loss=(0.2, 0.4)), horizon=20.0)
    core.reset(seeds=[11, 12, 13])
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for _ in range(60):
        r = core.step(rng.uniform(-1, 1, (3, 4, 3)))
        h.update(r.obs.tobytes()); h.update(r.reward.tobytes())
    h.update(core.sim.x.tobytes())
    return h.hexdigest()
"""


def _digest_here() -> str:
    """The snippet's digest in this process (the same code the subprocesses run)."""
    scope: dict = {}
    exec(SNIPPET, scope)  # noqa: S102 - the test's own fixed code
    return scope["digest"]()


def _start(env: dict) -> subprocess.Popen:
    """The snippet's digest, computed in a subprocess with ``env`` added to the environment."""
    return subprocess.Popen(
        [sys.executable, "-c", SNIPPET + "print(digest())\n"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **env},
    )


def start_fresh_digest(cache_dir: str) -> subprocess.Popen:
    """Start the snippet in a subprocess that compiles into the empty numba cache ``cache_dir``
    (``conftest.py`` starts it when collection ends, so the compile overlaps the suite)."""
    return _start({"NUMBA_CACHE_DIR": cache_dir})


def _digest_of(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    return out.strip().splitlines()[-1]


def test_same_seed_same_bits_across_processes_and_caches(tmp_path, request):
    early = getattr(request.config, "fresh_digest", None)  # started by conftest.py
    fresh_proc = early[0] if early else start_fresh_digest(str(tmp_path / "cache"))
    here = _digest_here()
    assert here == _digest_here()  # twice in one process
    cached = _digest_of(_start({}))  # uses the kernels cached by this test run
    fresh = _digest_of(fresh_proc)  # compiled anew, into an empty cache
    assert cached == here
    assert fresh == here
