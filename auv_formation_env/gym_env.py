"""Gymnasium views of the formation: centralised (all AUVs) and single-learner, each with a
batched vector twin (``vector_entry_point``). Registered on import of the package:

- ``auv_formation_env/Formation-v0``: one Box action ``(N * 3,)`` for all AUVs, observation the
  agents' observations concatenated ``(N * D,)``, reward the mean of the agents' rewards.
- ``auv_formation_env/FormationSingle-v0``: one learning AUV (default ``learner=4``, the one with
  two delayed neighbours); the others run the reference controller (zero residual). Observation
  ``(D,)``, action ``(3,)``, reward the learner's.

Time limits come from registration (``max_episode_steps``); the vector envs take the same number
as an argument and truncate themselves, with next-step autoreset (Gymnasium's default).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .checks import is_seed
from .env_core import OBS_BOUND, FormationCore, LazyRendering

__all__ = [
    "FormationEnv",
    "FormationSingleEnv",
    "FormationVectorEnv",
    "FormationSingleVectorEnv",
]


class _View:
    """How a gym view maps core arrays ``(B, N, ...)`` to its own (shared by single/vector)."""

    def __init__(self, core: FormationCore, learner: int | None) -> None:
        self.core = core
        n = core.n_auv
        if learner is None:
            self.idx = None
            self.obs_shape = (n * core.obs_dim,)
            self.act_shape = (n * 3,)
        else:
            if isinstance(learner, bool) or not isinstance(learner, (int, np.integer)):
                raise ValueError(f"learner must be an AUV number 1..{n}, got {learner!r}")
            if not 1 <= learner <= n:
                raise ValueError(f"learner must be an AUV number 1..{n}, got {learner}")
            self.idx = int(learner) - 1
            self.obs_shape = (core.obs_dim,)
            self.act_shape = (3,)

    def obs(self, obs: np.ndarray) -> np.ndarray:
        if self.idx is None:
            return obs.reshape(obs.shape[0], -1)
        return obs[:, self.idx]

    def action(self, action: np.ndarray) -> np.ndarray:
        b = self.core.num_envs
        a = np.asarray(action)
        if a.shape != (b,) + self.act_shape:
            want = self.act_shape if b == 1 else (b,) + self.act_shape
            raise ValueError(
                f"action must have shape {want}, got {a.shape[1:] if b == 1 else a.shape}"
            )
        if self.idx is None:
            return a.reshape(b, self.core.n_auv, 3)
        full = np.zeros((b, self.core.n_auv, 3))
        full[:, self.idx] = a
        return full

    def reward(self, reward: np.ndarray) -> np.ndarray:
        return reward.mean(axis=1) if self.idx is None else reward[:, self.idx]

    def info(self, info: dict, b: int | None) -> dict:
        sl = slice(None) if b is None else b
        out = {k: v[sl] for k, v in info.items()}
        if self.idx is not None:
            for k in ("true_error", "funnel_upper", "funnel_lower", "cost", "saturation"):
                out[k] = info[k][sl, self.idx] if b is None else info[k][b, self.idx]
            out["prediction_error"] = (
                info["prediction_error"][sl, self.idx]
                if b is None
                else info["prediction_error"][b, self.idx]
            )
        return out


class _GymBase(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, learner: int | None, render_mode: str | None = None, **kwargs: Any):
        self._rendering = LazyRendering(render_mode)
        kwargs.pop("max_episode_steps", None)
        self.render_mode = render_mode
        self._kwargs = dict(kwargs, learner=learner)
        self.core = FormationCore(num_envs=1, **kwargs)
        self.view = _View(self.core, learner)
        self.observation_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=self.view.obs_shape, dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=self.view.act_shape, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # a given seed is the core's seed (so a vector env seeded [s0, s1, ...] equals single
        # envs seeded s0, s1, ...); otherwise the env's generator draws one
        s = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        obs = self.core.reset(seeds=[s])
        self._rendering.reset(self.core)
        return self.view.obs(obs)[0], {}

    def step(self, action):
        r = self.core.step(self.view.action(np.asarray(action)[None]))
        self._rendering.step(self.core)
        # the time limit comes from registration (TimeLimit); the core's own is not used here
        info = self.view.info(r.info, 0)
        return (
            self.view.obs(r.obs)[0],
            float(self.view.reward(r.reward)[0]),
            bool(r.terminated[0]),
            False,
            info,
        )

    def render(self):
        return self._rendering.render(self.core)

    def close(self):
        self._rendering.close()


class FormationEnv(_GymBase):
    """Centralised view: one agent controls every AUV. Arguments: those of
    :class:`~auv_formation_env.env_core.FormationCore` and ``render_mode``."""

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        super().__init__(None, render_mode=render_mode, **kwargs)


class FormationSingleEnv(_GymBase):
    """One learning AUV (``learner``, 1-based, default 4), the others on the reference
    controller. Arguments: ``learner``, those of :class:`FormationCore`, ``render_mode``."""

    def __init__(self, learner: int = 4, render_mode: str | None = None, **kwargs: Any) -> None:
        super().__init__(learner, render_mode=render_mode, **kwargs)


class _VectorBase(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        learner: int | None,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ) -> None:
        self.core = FormationCore(num_envs=num_envs, **kwargs)
        self.view = _View(self.core, learner)
        self.num_envs = self.core.num_envs
        self.max_episode_steps = (
            self.core.max_steps if max_episode_steps is None else int(max_episode_steps)
        )
        self.single_observation_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=self.view.obs_shape, dtype=np.float32
        )
        self.single_action_space = spaces.Box(
            -1.0, 1.0, shape=self.view.act_shape, dtype=np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._ep_steps = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds = None
        elif is_seed(seed):
            seeds = [int(seed) + b for b in range(self.num_envs)]
        elif isinstance(seed, (list, tuple, np.ndarray)):
            seeds = list(seed)  # checked by the core: num_envs integers >= 0
        else:
            raise ValueError(
                f"seed must be an integer >= 0, a list of {self.num_envs} of them, or None; "
                f"got {seed!r}"
            )
        self._np_random_seed = seed
        obs = self.core.reset(seeds=seeds)
        self._autoreset[:] = False
        self._ep_steps[:] = 0
        return self.view.obs(obs), {}

    def step(self, actions):
        act = self.view.action(actions)
        r = self.core.step(act)
        self._ep_steps += 1
        reward = self.view.reward(r.reward).astype(np.float64)
        terminated = r.terminated.copy()
        truncated = (self._ep_steps >= self.max_episode_steps) & ~terminated
        info = self.view.info(r.info, None)
        if self._autoreset.any():
            # next-step autoreset: formations that ended last step restart now (their actions
            # of this step are ignored) and report a fresh start
            obs_reset = self.core.reset(only=self._autoreset)
            r.obs[self._autoreset] = obs_reset[self._autoreset]
            reward[self._autoreset] = 0.0
            terminated[self._autoreset] = False
            truncated[self._autoreset] = False
            self._ep_steps[self._autoreset] = 0
        obs = self.view.obs(self.core.observe()) if self._autoreset.any() else self.view.obs(r.obs)
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, info


class FormationVectorEnv(_VectorBase):
    """``num_envs`` centralised formations in one batched core."""

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any):
        super().__init__(num_envs, None, max_episode_steps=max_episode_steps, **kwargs)


class FormationSingleVectorEnv(_VectorBase):
    """``num_envs`` single-learner formations in one batched core."""

    def __init__(
        self,
        num_envs: int = 1,
        learner: int = 4,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ):
        super().__init__(num_envs, learner, max_episode_steps=max_episode_steps, **kwargs)
