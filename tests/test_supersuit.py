"""SuperSuit's vector conversion (the ``marl`` extra): a fixed N steps; a variable N is refused
by SuperSuit itself, naming its option (docs/envs/integration.md says which routes take one)."""

from __future__ import annotations

import numpy as np
import pytest

ss = pytest.importorskip("supersuit")

import auv_formation_env as afe  # noqa: E402
from auv_formation_env.env_core import RandomizeSpec  # noqa: E402


def test_a_fixed_n_runs_through_supersuit():
    vec = ss.pettingzoo_env_to_vec_env_v1(afe.parallel_env(horizon=1.0))
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (4, vec.observation_space.shape[0])
    for _ in range(12):  # past an episode end (10 steps): SuperSuit resets by itself
        obs, rew, term, trunc, _ = vec.step(np.zeros((4, 3), np.float32))
    assert np.isfinite(obs).all() and rew.shape == (4,)


def test_a_variable_n_is_refused_naming_the_option():
    env = afe.parallel_env(randomize=RandomizeSpec(n_auv=(3, 4)), horizon=1.0)
    with pytest.raises(Exception, match="black_death"):
        vec = ss.pettingzoo_env_to_vec_env_v1(env)
        vec.reset(seed=1)  # the episodes with 3 AUVs have a varying set of agents
        for _ in range(30):
            vec.step(np.zeros((4, 3), np.float32))
            vec.reset()
