"""The run figures and the benchmark figure leave the process's matplotlib backend alone."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.long
def test_figures_do_not_switch_the_backend(tmp_path):
    code = f"""
import matplotlib
matplotlib.use("svg")
from auv_formation_env import plotting
from auv_formation_env.runner import run
from auv_formation_env.scenario import paper
sc = paper().replace(horizon=2.0)
res = run(sc, record_every=10)
plotting.plot_all(res, sc, {str(tmp_path)!r})
import sys

import pytest
assert "matplotlib.pyplot" not in sys.modules, "pyplot was imported"
print(matplotlib.get_backend())
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "svg"
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs, "no figure written"
