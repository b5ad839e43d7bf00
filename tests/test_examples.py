"""Every example runs with a tiny budget (CleanRL-style), so the documented examples stay true."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).parent.parent / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("policy", ["random", "reference"])
def test_pettingzoo_rollout(policy, capsys):
    assert load("pettingzoo_rollout").main(["--policy", policy, "--horizon", "3"]) == 0
    assert "auv_4: return" in capsys.readouterr().out


def test_render_episode_gif(tmp_path):
    pytest.importorskip("imageio")
    out = tmp_path / "ep.gif"
    assert load("render_episode").main(["--out", str(out), "--horizon", "2", "--every", "10"]) == 0
    assert out.stat().st_size > 1000


def test_custom_scenario(capsys):
    assert load("custom_scenario").main(["--horizon", "3"]) == 0
    assert "wedge6: 6 AUVs" in capsys.readouterr().out
