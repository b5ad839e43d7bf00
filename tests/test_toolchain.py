"""The envs in the process-based vectorisers of the toolchains: Gymnasium's ``AsyncVectorEnv``
(fork, its default start method on Linux) and SB3's ``SubprocVecEnv`` (forkserver, a fresh
interpreter that only knows the module-qualified id). Each worker loads the cached kernel."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import auv_formation_env  # noqa: F401 - registers the bare ids for this process

QUALIFIED = "auv_formation_env:auv_formation_env/FormationSingle-v1"


def test_async_make_vec_with_two_fork_workers_equals_sync():
    kw = dict(num_envs=2, horizon=1.0, randomize=True)
    # run the kernel in this process first: forking after numba's threads started must work
    sync = gym.make_vec(QUALIFIED, vectorization_mode="sync", **kw)
    sync.reset(seed=3)
    sync.step(np.zeros((2, 3), dtype=np.float32))
    vec = gym.make_vec(
        QUALIFIED, vectorization_mode="async", vector_kwargs={"context": "fork"}, **kw
    )
    try:
        oa, ia = vec.reset(seed=3)
        ob, ib = sync.reset(seed=3)
        np.testing.assert_array_equal(oa, ob)
        assert set(ia) == set(ib)
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(20):  # two 10-step episodes and an autoreset
            act = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
            ra, rb = vec.step(act), sync.step(act)
            for x, y in zip(ra[:4], rb[:4], strict=True):
                np.testing.assert_array_equal(x, y)
            assert set(ra[4]) == set(rb[4])
            for k in ra[4]:
                np.testing.assert_array_equal(ra[4][k], rb[4][k], err_msg=k)
            ends += int(ra[3].sum())
        assert ends == 2  # each worker truncated at its horizon (step 10) and autoreset
    finally:
        vec.close()


def _make():
    return gym.make(QUALIFIED, horizon=1.0)


@pytest.mark.long
def test_sb3_subproc_vec_env_forkserver_on_the_module_qualified_id():
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    env = vec_env.SubprocVecEnv([_make, _make], start_method="forkserver")
    try:
        env.seed(0)
        obs = env.reset()
        assert obs.shape == (2, 40)
        for k in range(1, 13):
            obs, rew, done, infos = env.step(np.zeros((2, 3), dtype=np.float32))
            assert obs.shape == (2, 40) and rew.shape == (2,)
            assert all("cost" in i and "diverged" in i for i in infos)
            # the 10-step episodes end by truncation at the horizon (SB3 resets them itself)
            assert done.tolist() == [k == 10] * 2
            if k == 10:
                assert all(i["TimeLimit.truncated"] for i in infos)
                assert all(i["terminal_observation"].shape == (40,) for i in infos)
    finally:
        env.close()
