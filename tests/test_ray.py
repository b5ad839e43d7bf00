"""The Ray backend (optional extra ``distributed``): skipped when ray is not installed."""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("stable_baselines3")

from baselines.benchmark import run_benchmark  # noqa: E402
from baselines.ray_backend import evaluate_ray  # noqa: E402
from baselines.scoring import evaluate  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_benchmark_matches_local_exactly(tmp_path, local_ray):
    kw = dict(policies=["reference", "backstepping"], episodes=4, horizon=3.0)
    local = run_benchmark("quick", out=tmp_path / "local", **kw)
    remote = run_benchmark("quick", out=tmp_path / "ray", backend="ray", **kw)
    assert [r["summary"] for r in local] == [r["summary"] for r in remote]


def test_ray_evaluate_matches_local_per_episode(local_ray):
    a = evaluate("reference", "paper", episodes=3, seed=5, horizon=2.0, record=False)
    b = evaluate_ray("reference", "paper", episodes=3, seed=5, horizon=2.0, record=False)
    assert a["episodes"] == b["episodes"]
    # the same settings recorded (docs/baselines.md says results carry them)
    assert {k: v for k, v in a.items() if k != "summary"} == {
        k: v for k, v in b.items() if k != "summary"
    }
    assert b["residual_authority"] == 0.2 and b["control_period"] == pytest.approx(0.1)


@pytest.mark.parametrize("per_role", [False, True])
def test_rllib_ppo_trains_two_iterations_and_evaluate_runs_it(tmp_path, local_ray, per_role):
    pytest.importorskip("ray.rllib")
    from baselines.rllib_ppo import train_rllib

    path = train_rllib(
        tmp_path / "rllib", iterations=2, per_role=per_role, env_config={"horizon": 5.0}
    )
    res = evaluate(
        str(path), "paper", episodes=2, seed=0, horizon=2.0, record=False, allow_pickle=True
    )
    assert len(res["episodes"]) == 2
    assert res["summary"]["iae_total"]["mean"] > 0


def test_rllib_wrapper_runs_a_variable_number_of_auvs():
    """RLlib's ParallelPettingZooEnv with absent_at_reset="omit": both sizes, whole episodes."""
    import numpy as np
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import auv_formation_env as afe
    from auv_formation_env.env_core import RandomizeSpec

    pz = afe.parallel_env(
        randomize=RandomizeSpec(n_auv=(2, 4)), horizon=0.5, absent_at_reset="omit"
    )
    env = ParallelPettingZooEnv(pz)
    sizes = set()
    for ep in range(8):
        obs, _ = env.reset(seed=ep)
        sizes.add(len(obs))
        assert sorted(obs) == [f"auv_{i + 1}" for i in range(len(obs))]
        for _ in range(5):
            obs, rew, term, trunc, _ = env.step({a: np.zeros(3, np.float32) for a in obs})
            assert set(rew) == set(pz.agents) or trunc["__all__"]
        assert trunc["__all__"]
    assert sizes == {2, 4}
