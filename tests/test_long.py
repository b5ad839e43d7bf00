"""Long runs (marked slow: ``pytest -m slow``; not in the default CI run)."""

from __future__ import annotations

import resource

import numpy as np
import pytest

from auv_formation_env import scenario as scn
from auv_formation_env.core import Simulation
from auv_formation_env.env_core import FormationCore


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@pytest.mark.slow
def test_one_hour_paper_run_stays_finite_with_bounded_memory():
    sim = Simulation(scn.paper().replace(horizon=3600.0))
    sim.advance(30000)
    before = _rss_mb()
    for _ in range(11):
        sim.advance(30000)
    assert np.all(np.isfinite(sim.state)) and (sim.status < 0).all()
    assert _rss_mb() - before < 20.0  # buffers are bounded: no growth with time


@pytest.mark.slow
def test_a_million_randomised_env_steps_stay_finite():
    core = FormationCore(num_envs=256, randomize=True, horizon=60.0)
    core.reset(seeds=list(range(256)))
    rng = np.random.default_rng(0)
    before = None
    steps = 0
    while steps < 1_000_000:
        r = core.step(rng.uniform(-1, 1, (256, 4, 3)))
        steps += 256
        done = r.terminated | r.truncated
        if done.any():
            core.reset(only=done)
        assert np.all(np.isfinite(r.obs)) and np.all(np.isfinite(r.reward))
        if steps == 256 * 200:
            before = _rss_mb()
    assert np.all(np.isfinite(core.sim.x))
    assert _rss_mb() - before < 50.0
