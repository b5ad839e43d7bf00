"""The scenario files of benchmarks/guard_scenarios.py are what its docstring says: the paper's
vehicles or mild per-AUV variations of their masses and limits, delays below 5 s."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from auv_formation_env.scenario import builtin, loads

_PATH = Path(__file__).parents[1] / "benchmarks" / "guard_scenarios.py"


@pytest.fixture(scope="module")
def scenarios():
    pytest.importorskip("stable_baselines3")  # the script imports baselines.scoring
    spec = importlib.util.spec_from_file_location("guard_scenarios", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.scenarios()


def test_delays_stay_below_5_s_and_vehicles_stay_mild(scenarios):
    paper = builtin("paper")
    assert len(scenarios) == 5
    for name, sc in scenarios.items():
        links = [link for link in sc.links if link is not None]
        assert links, name
        for link in links:
            assert link.delay.bound < 5.0, (name, link.delay)
        for veh in sc.vehicles:
            assert 0.85 <= veh.mass / paper.vehicles[0].mass <= 1.15, name
        for act in sc.actuators:
            for u, u0 in zip(act.u_max, paper.actuators[0].u_max, strict=True):
                assert 0.65 <= u / u0 <= 1.25, name
        assert loads(sc.to_toml()) == sc  # a file a user can save, edit and load


def test_the_families_differ_as_documented(scenarios):
    assert scenarios["acoustic_n8"].n_auv == 8 and scenarios["mixed_n6"].n_auv == 6
    long = [link for link in scenarios["bernoulli_long"].links if link is not None]
    assert all(link.period == 0.5 and link.loss.model == "bernoulli" for link in long)
    limits = {a.u_max for a in scenarios["per_auv_limits"].actuators}
    assert len(limits) == 4  # one limit per AUV
