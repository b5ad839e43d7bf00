"""A stable-baselines3 VecEnv over the batched core: one slot per AUV (parameter sharing).

Slot ``b * N + i`` is AUV ``i + 1`` of formation ``b``. All AUVs of a formation end their episode
together; the adapter then restarts that formation (SB3's convention: ``terminal_observation``
and ``TimeLimit.truncated`` in the slot's info, the new first observation returned).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from auv_formation_env.env_core import OBS_BOUND, FormationCore

from .config import SIZE_SEED_STRIDE

__all__ = ["FormationSB3VecEnv", "ConcatSB3VecEnv"]


class _SlotVecEnv(VecEnv):
    """What both VecEnvs here answer alike: attributes and methods are the VecEnv's own (one
    object serves every slot), nothing is wrapped."""

    render_mode = None

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._idx(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._idx(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._idx(indices))

    def _idx(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)


class FormationSB3VecEnv(_SlotVecEnv):
    """``B`` formations of ``N`` AUVs as ``B * N`` SB3 slots.

    Args:
        num_formations: ``B``.
        seed: base seed of the formations' episodes (formation ``b`` starts at ``seed + b``;
            later episodes draw from each formation's seeded stream).
        **kwargs: arguments of :class:`~auv_formation_env.env_core.FormationCore`
            (``scenario``, ``randomize``, ``action_mode``, ``reward``, ...).
    """

    def __init__(self, num_formations: int = 8, seed: int = 0, **kwargs: Any) -> None:
        self.core = FormationCore(num_envs=num_formations, **kwargs)
        self.n_form = self.core.num_envs
        self.n_auv = self.core.n_auv
        obs_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(self.core.obs_dim,), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        super().__init__(self.n_form * self.n_auv, obs_space, act_space)
        self._base_seed = int(seed)
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, dtype=np.int64)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is not None:
            self._base_seed = int(seed)
        return [self._base_seed + b for b in range(self.n_form) for _ in range(self.n_auv)]

    def reset(self) -> np.ndarray:
        obs = self.core.reset(seeds=[self._base_seed + b for b in range(self.n_form)])
        self._ep_return[:] = 0.0
        self._ep_len[:] = 0
        return obs.reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.n_form, self.n_auv, 3)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        r = self.core.step(self._actions)
        self._actions = None
        done_f = r.terminated | r.truncated
        obs = r.obs.reshape(self.num_envs, -1)
        rew = r.reward.reshape(-1).astype(np.float32)
        self._ep_return += rew
        self._ep_len += 1
        dones = np.repeat(done_f, self.n_auv)
        infos: list[dict[str, Any]] = [{"cost": c} for c in r.info["cost"].reshape(-1).tolist()]
        if done_f.any():
            trunc = np.repeat(r.truncated & ~r.terminated, self.n_auv)
            for k in np.flatnonzero(dones):
                infos[k]["terminal_observation"] = obs[k].copy()
                infos[k]["TimeLimit.truncated"] = bool(trunc[k])
                infos[k]["episode"] = {"r": float(self._ep_return[k]), "l": int(self._ep_len[k])}
            new = self.core.reset(only=done_f).reshape(self.num_envs, -1)
            obs = np.where(dones[:, None], new, obs)
            self._ep_return[dones] = 0.0
            self._ep_len[dones] = 0
        return obs, rew, dones, infos


class ConcatSB3VecEnv(_SlotVecEnv):
    """Several :class:`FormationSB3VecEnv` (for example formations of different sizes) as one
    VecEnv: their slots one after the other, in the order given. They must share the observation
    and action spaces (the same number of neighbour slots ``K``).

    Args:
        envs: the vector envs; each keeps its own core, seed and episodes.
        seed_stride: :meth:`seed` gives env ``k`` the base seed ``seed + k * seed_stride``.
    """

    def __init__(
        self, envs: Sequence[FormationSB3VecEnv], seed_stride: int = SIZE_SEED_STRIDE
    ) -> None:
        envs = list(envs)
        if not envs:
            raise ValueError("ConcatSB3VecEnv needs at least one env")
        first = envs[0]
        for k, e in enumerate(envs):
            if e.observation_space != first.observation_space:
                raise ValueError(
                    f"env {k} observes {e.observation_space.shape}, env 0 "
                    f"{first.observation_space.shape}: give every core the same max_neighbours"
                )
        self.envs = envs
        self.seed_stride = int(seed_stride)
        self._bounds = np.cumsum([0] + [e.num_envs for e in envs])
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)

    def _parts(self, x: np.ndarray) -> list[np.ndarray]:
        return [x[a:b] for a, b in zip(self._bounds[:-1], self._bounds[1:], strict=True)]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        out: list[int | None] = []
        for k, e in enumerate(self.envs):
            out += e.seed(None if seed is None else seed + k * self.seed_stride)
        return out

    def reset(self) -> np.ndarray:
        return np.concatenate([e.reset() for e in self.envs])

    def step_async(self, actions: np.ndarray) -> None:
        for e, a in zip(self.envs, self._parts(np.asarray(actions)), strict=True):
            e.step_async(a)

    def step_wait(self):
        parts = [e.step_wait() for e in self.envs]
        obs = np.concatenate([p[0] for p in parts])
        rew = np.concatenate([p[1] for p in parts])
        dones = np.concatenate([p[2] for p in parts])
        infos = [i for p in parts for i in p[3]]
        return obs, rew, dones, infos

    def close(self) -> None:
        for e in self.envs:
            e.close()
