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


def _digest_in_subprocess(env: dict) -> str:
    out = subprocess.run(
        [sys.executable, "-c", SNIPPET + "print(digest())\n"],
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, **env},
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def test_same_seed_same_bits_across_processes_and_caches(tmp_path):
    here = _digest_here()
    assert here == _digest_here()  # twice in one process
    cached = _digest_in_subprocess({})  # uses the kernels cached by this test run
    fresh = _digest_in_subprocess({"NUMBA_CACHE_DIR": str(tmp_path / "cache")})  # compiles anew
    assert cached == here
    assert fresh == here
