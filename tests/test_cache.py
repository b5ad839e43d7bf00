"""The kernels' cache directory (_cache.py): keyed by a digest of every compiled source, so an
edit to a function inlined from another module recompiles, and nothing is written into the
package's directory."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import auv_formation_env
from auv_formation_env import _cache

# communication.prestart_delays (cached) inlines signals.sig_value from another module: the
# case numba's own cache missed (it keys a function by its own file only)
_PROBE = """
import numpy as np
from auv_formation_env import _cache
from auv_formation_env.communication import DM_RECEIVE_TIME, L_DELAY_MODEL, N_LINKROW
from auv_formation_env.communication import prestart_delays
lrow = np.zeros((1, 1, N_LINKROW)); lrow[0, 0, L_DELAY_MODEL] = DM_RECEIVE_TIME
lsig = np.zeros((1, 1, 2)); lsig[0, 0, 0] = 0.5
out = np.zeros((1, 1))
prestart_delays(lrow, lsig, np.zeros((1, 2, 10)), np.array([1]), np.array([0]),
                np.array([0]), out)
print(out[0, 0], sum(prestart_delays.stats.cache_hits.values()), _cache.cache_dir())
"""


def _probe(pkg_parent: Path, cache_home: Path) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env.update(XDG_CACHE_HOME=str(cache_home), PYTHONPATH=str(pkg_parent))
    r = subprocess.run(
        [sys.executable, "-c", _PROBE],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=str(pkg_parent),
    )
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


def test_edit_to_an_inlined_phase_recompiles(tmp_path):
    src = Path(auv_formation_env.__file__).resolve().parent
    copy = tmp_path / "tree" / "auv_formation_env"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__", "*.nb?"))
    home = tmp_path / "cache"
    value, hits, where = _probe(copy.parent, home)
    assert float(value) == 0.5 and hits == "0"  # compiled
    value, hits, where_again = _probe(copy.parent, home)
    assert float(value) == 0.5 and hits != "0" and where_again == where  # loaded
    # edit the inlined function in signals.py (not the module of the cached function)
    sig = copy / "signals.py"
    text = sig.read_text()
    assert "    v = row[0] + row[1] * t\n" in text
    sig.write_text(
        text.replace("    v = row[0] + row[1] * t\n", "    v = row[0] + row[1] * t + 1.0\n", 1)
    )
    value, hits, where_edited = _probe(copy.parent, home)
    assert float(value) == 1.5 and hits == "0"  # recompiled with the edit
    assert where_edited != where and Path(where_edited).parent == Path(where).parent
    assert Path(where).is_relative_to(home)
    # nothing written beside the package's sources
    assert not list(copy.rglob("*.nbi")) and not list(copy.rglob("*.nbc"))


def test_user_cache_dir_is_respected(tmp_path):
    """With NUMBA_CACHE_DIR set, the kernels go to a digest-named folder inside it."""
    env = {k: v for k, v in os.environ.items()}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    r = subprocess.run(
        [sys.executable, "-c", "from auv_formation_env import _cache; print(_cache.cache_dir())"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    got = Path(r.stdout.strip())
    assert got == tmp_path / "auv_formation_env" / _cache.source_digest()


def test_digest_covers_every_compiled_module():
    names = {p.name for p in _cache._compiled_sources()}
    # layout.py has no numba function, but the compiled code freezes its constants
    for must in (
        "kernel.py",
        "dynamics.py",
        "estimators.py",
        "signals.py",
        "env_core.py",
        "layout.py",
    ):
        assert must in names
    for free in ("cli.py", "core.py", "state.py", "onboard.py"):  # no numba function there:
        assert free not in names  # editing them recompiles nothing


def test_a_corrupt_cache_entry_is_rebuilt(tmp_path):
    """A truncated cache file (issue 27, item 9: at d549392 every later run failed with
    UnpicklingError) is compiled again with one line saying so, and the run succeeds."""
    src = Path(auv_formation_env.__file__).resolve().parent
    copy = tmp_path / "tree" / "auv_formation_env"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__", "*.nb?"))
    home = tmp_path / "cache"
    value, hits, where = _probe(copy.parent, home)
    data = list(Path(where).glob("communication.prestart_delays-*.nbc"))
    assert data
    for f in data:
        f.write_bytes(f.read_bytes()[:100])  # truncated
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env.update(XDG_CACHE_HOME=str(home), PYTHONPATH=str(copy.parent))
    r = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=300, env=env
    )
    assert r.returncode == 0, r.stderr
    assert float(r.stdout.split()[0]) == 0.5
    assert "could not be read" in r.stderr and "compiling it again" in r.stderr
    # and the entry is good again
    value, hits, _ = _probe(copy.parent, home)
    assert float(value) == 0.5 and hits != "0"
