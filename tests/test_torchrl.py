"""TorchRL's PettingZooWrapper on the ParallelEnv (optional extra ``marl``): skipped when torchrl
is not installed."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import auv_formation_env as afe  # noqa: E402
from auv_formation_env.env_core import INFO_KEYS, RandomizeSpec  # noqa: E402


def test_fixed_n_specs_and_rollout_with_infos():
    env = PettingZooWrapper(afe.parallel_env(horizon=1.0), return_state=True)
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(25, break_when_any_done=False)
    assert td.batch_size == torch.Size([25])
    info = td["next", "auv", "info"]
    assert set(info.keys()) == set(INFO_KEYS)
    assert info["true_error"].shape == (25, 4, 3) and info["cost"].shape == (25, 4)
    # 10-step episodes (horizon 1 s), truncated, each restarted by TorchRL
    done = td["next", "done"].squeeze(-1)
    assert done.nonzero().flatten().tolist() == [9, 19]
    assert td["next", "truncated"].squeeze(-1).equal(done)
    t = info["time"][:, 0]
    np.testing.assert_allclose(t[:10].numpy(), np.arange(1, 11) * 0.1, rtol=1e-6)
    np.testing.assert_allclose(t[10:12].numpy(), [0.1, 0.2], rtol=1e-6)  # a new episode
    # the infos are the env's own: replay the same actions and seed on a plain env
    plain = afe.parallel_env(horizon=1.0)
    plain.reset(seed=0)
    for k in range(10):
        act = {f"auv_{i + 1}": td["auv", "action"][k, i].numpy() for i in range(4)}
        _, _, _, _, infos = plain.step(act)
        for i in range(4):
            for key in INFO_KEYS:
                np.testing.assert_allclose(
                    info[key][k, i].numpy(), np.float32(infos[f"auv_{i + 1}"][key]), rtol=1e-6
                )
    assert td["next", "auv", "reward"].shape == (25, 4, 1)


def test_variable_n_specs_and_rollout_with_masks():
    spec = RandomizeSpec(n_auv=(2, 4))
    env = PettingZooWrapper(
        afe.parallel_env(randomize=spec, horizon=1.0), use_mask=True, done_on_any=False
    )
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(44, break_when_any_done=False)  # four 10-step episodes and their resets
    mask = td["auv", "mask"]
    counts = mask.sum(-1)
    assert set(counts.tolist()) == {2, 4}  # both sizes were drawn
    assert mask[:, :2].all()  # auv_1 and auv_2 are always present
    info = td["next", "auv", "info"]
    assert set(info.keys()) == set(INFO_KEYS)
    assert info["cost"].shape == (44, 4)
    # absent agents (the mask of the agents that act in the step) report zeros; present ones
    # the formation's time (TorchRL's "next" mask is all False after an episode's last step)
    absent = ~mask
    assert absent.any()
    assert (info["time"][absent] == 0).all() and (info["true_error"][absent] == 0).all()
    assert (info["time"][~absent] > 0).all()
    done = td["next", "done"].squeeze(-1)
    assert done.sum() == 4
