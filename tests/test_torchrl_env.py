"""The native batched TorchRL env (optional extra ``marl``): specs, equality with the PettingZoo
env for the same seeds, partial resets, refusals. Skipped when torchrl is not installed."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import auv_formation_env as afe  # noqa: E402
from auv_formation_env.env_core import INFO_KEYS, RandomizeSpec  # noqa: E402
from auv_formation_env.torchrl_env import FormationTorchEnv  # noqa: E402

SHORT = {"horizon": 1.0}  # 10-step episodes


def test_specs_pass_torchrl_check():
    check_env_specs(FormationTorchEnv(num_envs=3, **SHORT))
    check_env_specs(FormationTorchEnv(num_envs=2, state=False, randomize=True, **SHORT))


def test_rollout_equals_pettingzoo_envs_side_by_side():
    """Formation b of a seeded rollout (auto-resets included) is the PettingZoo env reset with
    seed + b, then reset without a seed at each episode end, fed the same actions."""
    env = FormationTorchEnv(num_envs=3, **SHORT)
    env.set_seed(7)
    steps = 25  # two episode ends, each auto-reset
    td = env.rollout(steps, break_when_any_done=False)
    assert td.batch_size == torch.Size([3, steps])
    assert td["next", "done"].squeeze(-1).sum(-1).tolist() == [2, 2, 2]
    for b in range(3):
        pz = afe.parallel_env(**SHORT)
        obs, infos = pz.reset(seed=7 + b)
        for k in range(steps):
            got = td[b, k]
            want = np.stack([obs[a] for a in pz.agents])
            np.testing.assert_array_equal(got["auv", "observation"].numpy(), want)
            np.testing.assert_array_equal(got["state"].numpy(), pz.state())
            act = got["auv", "action"].numpy()
            obs, rew, term, trunc, infos = pz.step(
                {a: act[i] for i, a in enumerate(pz.possible_agents)}
            )
            nxt = got["next"]
            want_r = np.array([rew[a] for a in pz.possible_agents], np.float32)
            np.testing.assert_array_equal(nxt["auv", "reward"].numpy()[:, 0], want_r)
            np.testing.assert_array_equal(
                nxt["auv", "observation"].numpy(), np.stack([obs[a] for a in pz.possible_agents])
            )
            for key in INFO_KEYS:
                want_i = np.array([infos[a][key] for a in pz.possible_agents])
                np.testing.assert_array_equal(
                    nxt["auv", "info", key].numpy(),
                    want_i.astype(nxt["auv", "info", key].numpy().dtype),
                )
            done = all(term.values()) or all(trunc.values())
            assert bool(nxt["done"]) == done
            if done:
                obs, infos = pz.reset()


def test_partial_reset_restarts_only_the_masked_formations():
    env = FormationTorchEnv(num_envs=2, **SHORT)
    env.set_seed(0)
    td = env.reset()
    zero = torch.zeros(2, 4, 3)
    for _ in range(3):
        td["auv", "action"] = zero
        td = env.step(td)["next"]
    before = td["auv", "info", "time"].clone()
    out = env.reset(td.set("_reset", torch.tensor([[True], [False]])))
    t = out["auv", "info", "time"]
    assert torch.all(t[0] == 0.0) and torch.equal(t[1], before[1])


def test_refusals_name_what_is_allowed():
    with pytest.raises(ValueError, match="num_envs must be an integer"):
        FormationTorchEnv(num_envs=0)
    with pytest.raises(ValueError, match="render_mode"):
        FormationTorchEnv(num_envs=1, render_mode="human")
    env = FormationTorchEnv(num_envs=2, **SHORT)
    with pytest.raises(ValueError, match="seed must be"):
        env.set_seed(-1)
    td = env.reset()
    td["auv", "action"] = torch.full((2, 4, 3), float("nan"))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(td)


VARIABLE = RandomizeSpec(n_auv=(3, 4, 6))


def test_variable_n_specs_pass_torchrl_check():
    env = FormationTorchEnv(num_envs=4, randomize=VARIABLE, **SHORT)
    check_env_specs(env)
    assert env.n_agents == 6 and env.observation_spec["state"].shape == (4, 1 + 20 * 6)


def test_variable_n_rollout_equals_pettingzoo_envs_padded():
    """With n_auv choices, formation b is the PettingZoo env of the same choices seeded 7 + b:
    each episode's N is the one it draws, the present AUVs' observations, rewards and infos
    are its, the absent ones are masked out and zero, and the state is its state."""
    env = FormationTorchEnv(num_envs=4, randomize=VARIABLE, **SHORT)
    env.set_seed(7)
    steps = 25
    td = env.rollout(steps, break_when_any_done=False)
    seen_n = set()
    for b in range(4):
        pz = afe.parallel_env(randomize=VARIABLE, **SHORT)
        obs, infos = pz.reset(seed=7 + b)
        for k in range(steps):
            got = td[b, k]
            n = len(pz.agents)
            seen_n.add(n)
            mask = got["auv", "mask"].numpy()
            assert mask.tolist() == [i < n for i in range(6)]
            np.testing.assert_array_equal(
                got["auv", "observation"].numpy()[:n], np.stack([obs[a] for a in pz.agents])
            )
            assert not got["auv", "observation"].numpy()[n:].any()
            np.testing.assert_array_equal(got["state"].numpy(), pz.state())
            act = got["auv", "action"].numpy()
            present = list(pz.agents)  # a step that ends the episode empties pz.agents
            obs, rew, term, trunc, infos = pz.step({a: act[i] for i, a in enumerate(present)})
            nxt = got["next"]
            r = nxt["auv", "reward"].numpy()[:, 0]
            np.testing.assert_array_equal(r[:n], np.array([rew[a] for a in present], np.float32))
            assert not r[n:].any()
            np.testing.assert_array_equal(
                nxt["auv", "observation"].numpy()[:n], np.stack([obs[a] for a in present])
            )
            err = nxt["auv", "info", "true_error"].numpy()
            want = np.array([infos[a]["true_error"] for a in present], np.float32)
            np.testing.assert_array_equal(err[:n], want)
            done = all(term.values()) or all(trunc.values())
            assert bool(nxt["done"]) == done
            if done:
                obs, infos = pz.reset()
    assert len(seen_n) >= 2, "the rollout should meet more than one N"
