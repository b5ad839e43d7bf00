"""Gymnasium views of the formation: centralised (all AUVs) and single-learner, each with a
batched vector twin (``vector_entry_point``). Registered on import of the package:

- ``auv_formation_env/Formation-v1``: one Box action ``(N * 3,)`` for all AUVs, observation the
  agents' observations concatenated ``(N * D,)``, reward the mean of the agents' rewards.
- ``auv_formation_env/FormationSingle-v1``: one learning AUV (default ``learner=4``, the one with
  two delayed neighbours); the others run the reference controller (zero residual). Observation
  ``(D,)``, action ``(3,)``, reward the learner's.

Make them by the module-qualified id, e.g.
``gymnasium.make("auv_formation_env:auv_formation_env/FormationSingle-v1")``: Gymnasium imports
the package (which registers the ids) before it looks the id up, so the same call also works in
a fresh interpreter, such as a ``spawn`` or ``forkserver`` worker of ``AsyncVectorEnv`` or
SB3's ``SubprocVecEnv``, where the bare id is not registered.

**Episode length.** Every view ends its own episodes (``truncated``) after ``horizon /
control_period`` steps (the scenario's horizon by default: 300 s = 3000 steps of 0.1 s), made
directly or through ``gymnasium.make``/``make_vec`` in any vectorization mode; the ids register
no ``max_episode_steps``. Gymnasium's ``max_episode_steps=N`` (the ``TimeLimit`` wrapper of
``make``, or an argument of the classes here) ends episodes after ``N`` steps when that comes
first; it cannot make them longer than the horizon (pass a longer ``horizon`` for that).
The vector envs autoreset on the next step (Gymnasium's default), as ``SyncVectorEnv`` does.

**Infos** (reset and step alike, keys :data:`~auv_formation_env.env_core.INFO_KEYS`): the
single-learner view reports the learner's values (``true_error`` and the funnel ``(3,)`` arrays,
``cost``, ``saturation``, ``prediction_error`` floats), the centralised view every AUV's
(``(N, 3)`` and ``(N,)`` arrays); both add ``time`` (float, s), ``diverged`` (bool) and
``faults_active`` (int). At reset the per-period ``cost`` and ``saturation`` are zero. The vector
envs report them as ``SyncVectorEnv`` does: each key batched ``(B, ...)`` with its ``"_key"``
mask, at a reset step the reset's info.

**Seeds** are integers in ``[0, 2**62)``; a vector env's ``reset(seed=s)`` gives formation ``b``
the seed ``s + b`` (so ``s <= 2**62 - num_envs``), or takes a list of ``num_envs`` seeds. A
refused seed raises ``ValueError`` before the env changes.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .checks import MAX_SEED, SEED_RANGE, is_count, is_seed
from .env_core import AGENT_INFO_KEYS, OBS_BOUND, FormationCore, LazyRendering

__all__ = [
    "FormationEnv",
    "FormationSingleEnv",
    "FormationVectorEnv",
    "FormationSingleVectorEnv",
]

#: dtypes of the per-formation infos, as ``SyncVectorEnv`` batches one env's Python values.
_FORMATION_INFO = {
    "time": (float, np.float64),
    "diverged": (bool, np.bool_),
    "faults_active": (int, np.int64),
}


def _episode_steps(core: FormationCore, max_episode_steps: int | None) -> int:
    """The truncation step: the horizon's, or ``max_episode_steps`` when it comes first."""
    if max_episode_steps is None:
        return core.max_steps
    if not is_count(max_episode_steps):
        raise ValueError(f"max_episode_steps must be an integer >= 1, got {max_episode_steps!r}")
    n = int(max_episode_steps)
    if n > core.max_steps:
        warnings.warn(
            f"max_episode_steps={n} is longer than the horizon ({core.horizon:g} s = "
            f"{core.max_steps} steps of {core.control_period:g} s); episodes end at the "
            f"horizon. Pass horizon={n * core.control_period:g} for longer episodes.",
            stacklevel=4,
        )
        return core.max_steps
    return n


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

    def info(self, info: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The view's infos of every formation: arrays ``(B, ...)`` (module docstring)."""
        out = {}
        for k in AGENT_INFO_KEYS:
            v = info[k] if self.idx is None else info[k][:, self.idx]
            out[k] = np.array(v, dtype=np.float64)
        for k, (_, dtype) in _FORMATION_INFO.items():
            out[k] = np.array(info[k], dtype=dtype)
        return out

    def single_info(self, info: dict[str, np.ndarray]) -> dict[str, Any]:
        """One formation's infos as one Gymnasium env reports them: Python scalars (float, bool,
        int) and numpy arrays, so ``SyncVectorEnv`` batches them to the vector envs' dtypes."""
        out: dict[str, Any] = {}
        for k, v in self.info(info).items():
            v = v[0]
            if v.ndim == 0:
                out[k] = _FORMATION_INFO[k][0](v) if k in _FORMATION_INFO else float(v)
            else:
                out[k] = v
        return out


def _vector_info(info: dict[str, np.ndarray], b: int) -> dict[str, np.ndarray]:
    """``info`` with the ``"_key"`` masks of ``SyncVectorEnv`` (every formation reports every
    key), in its order (each key followed by its mask)."""
    out = {}
    for k, v in info.items():
        out[k] = v
        out[f"_{k}"] = np.ones(b, dtype=np.bool_)
    return out


class _GymBase(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        learner: int | None,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ):
        self._rendering = LazyRendering(render_mode)
        self.render_mode = render_mode
        self.core = FormationCore(num_envs=1, **kwargs)
        self.view = _View(self.core, learner)
        #: The step after which episodes truncate (module docstring).
        self.max_episode_steps = _episode_steps(self.core, max_episode_steps)
        self.observation_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=self.view.obs_shape, dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=self.view.act_shape, dtype=np.float32)
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # checked before anything changes (the env's generator included): a refused reset
        # leaves the env as it was
        if seed is not None:
            if not is_seed(seed):
                raise ValueError(f"seed must be {SEED_RANGE} (or None), got {seed!r}")
            seed = int(seed)  # numpy integers too (Gymnasium's seeding takes Python ints)
        super().reset(seed=seed)
        # A given seed is the core's seed (so a vector env seeded [s0, s1, ...] equals single
        # envs seeded s0, s1, ...). Without one, the core draws the next seed from its own
        # stream, which the last seed started, as the vector envs' autoreset does; only a first
        # reset without any seed takes one from the env's generator.
        if seed is not None:
            seeds = [int(seed)]
        elif not self._seeded:
            seeds = [int(self.np_random.integers(0, 2**31 - 1))]
        else:
            seeds = None
        self._seeded = True
        obs = self.core.reset(seeds=seeds)
        self._rendering.reset(self.core)
        if self.render_mode == "human":  # Gymnasium's convention: human frames come by themselves
            self.render()
        return self.view.obs(obs)[0], self.view.single_info(self.core.reset_info())

    def step(self, action):
        r = self.core.step(self.view.action(np.asarray(action)[None]))
        self._rendering.step(self.core)
        if self.render_mode == "human":
            self.render()
        terminated = bool(r.terminated[0])
        truncated = not terminated and int(self.core.steps[0]) >= self.max_episode_steps
        return (
            self.view.obs(r.obs)[0],
            float(self.view.reward(r.reward)[0]),
            terminated,
            truncated,
            self.view.single_info(r.info),
        )

    def render(self):
        return self._rendering.render(self.core)

    def close(self):
        self._rendering.close()


class FormationEnv(_GymBase):
    """Centralised view: one agent controls every AUV.

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        max_episode_steps: end episodes after this many steps if that comes before the horizon
            (module docstring); default the horizon's.
        **kwargs: those of :class:`~auv_formation_env.env_core.FormationCore` (``horizon`` [s]
            and ``control_period`` [s] set the episode length).

    Example (the module-qualified id also works in spawned or forkserver workers)::

        env = gymnasium.make("auv_formation_env:auv_formation_env/Formation-v1", horizon=60.0)
    """

    def __init__(
        self, render_mode: str | None = None, max_episode_steps: int | None = None, **kwargs: Any
    ) -> None:
        super().__init__(
            None, render_mode=render_mode, max_episode_steps=max_episode_steps, **kwargs
        )


class FormationSingleEnv(_GymBase):
    """One learning AUV, the others on the reference controller.

    Args:
        learner: the learning AUV, 1-based (default 4).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        max_episode_steps: end episodes after this many steps if that comes before the horizon
            (module docstring); default the horizon's.
        **kwargs: those of :class:`~auv_formation_env.env_core.FormationCore` (``horizon`` [s]
            and ``control_period`` [s] set the episode length).

    Example (the module-qualified id also works in spawned or forkserver workers)::

        env = gymnasium.make("auv_formation_env:auv_formation_env/FormationSingle-v1")
    """

    def __init__(
        self,
        learner: int = 4,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            learner, render_mode=render_mode, max_episode_steps=max_episode_steps, **kwargs
        )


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
        #: The step after which episodes truncate (module docstring).
        self.max_episode_steps = _episode_steps(self.core, max_episode_steps)
        self.single_observation_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=self.view.obs_shape, dtype=np.float32
        )
        self.single_action_space = spaces.Box(
            -1.0, 1.0, shape=self.view.act_shape, dtype=np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        # every seed is checked before anything changes: a refused reset leaves the env as it
        # was. Formation b of a reset with one integer s gets s + b, so s + num_envs - 1 must
        # stay a seed too.
        last = MAX_SEED - self.num_envs
        if seed is None:
            seeds = None
        elif is_seed(seed) and int(seed) <= last:
            seeds = [int(seed) + b for b in range(self.num_envs)]
        elif isinstance(seed, (list, tuple)) or (isinstance(seed, np.ndarray) and seed.ndim == 1):
            seeds = list(seed)  # checked by the core: num_envs integers in [0, 2**62)
        else:
            raise ValueError(
                f"seed must be an integer >= 0 and <= 2**62 - {self.num_envs} (formation b gets "
                f"seed + b, below 2**62), a list of {self.num_envs} integers >= 0 and < 2**62, "
                f"or None; got {seed!r}"
            )
        obs = self.core.reset(seeds=seeds)
        self._np_random_seed = seed
        self._autoreset[:] = False
        info = _vector_info(self.view.info(self.core.reset_info()), self.num_envs)
        return self.view.obs(obs), info

    def step(self, actions):
        act = self.view.action(actions)
        r = self.core.step(act)
        reward = self.view.reward(r.reward).astype(np.float64)
        terminated = r.terminated.copy()
        truncated = (self.core.steps >= self.max_episode_steps) & ~terminated
        obs, info = r.obs, r.info
        again = self._autoreset
        if again.any():
            # next-step autoreset: formations that ended last step restart now (their actions
            # of this step are ignored) and report the reset's observation and info, as
            # SyncVectorEnv does; their seeds come from their own streams (as a single env's)
            obs = self.core.reset(only=again)
            fresh = self.core.reset_info()
            info = {
                k: np.where(again.reshape((-1,) + (1,) * (v.ndim - 1)), fresh[k], v)
                for k, v in info.items()
            }
            reward[again] = 0.0
            terminated[again] = False
            truncated[again] = False
        self._autoreset = terminated | truncated
        info = _vector_info(self.view.info(info), self.num_envs)
        return self.view.obs(obs), reward, terminated, truncated, info


class FormationVectorEnv(_VectorBase):
    """``num_envs`` centralised formations in one batched core (the ``vector_entry_point`` of
    ``Formation-v1``; arguments as :class:`FormationEnv`'s, less ``render_mode``)."""

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any):
        super().__init__(num_envs, None, max_episode_steps=max_episode_steps, **kwargs)


class FormationSingleVectorEnv(_VectorBase):
    """``num_envs`` single-learner formations in one batched core (the ``vector_entry_point``
    of ``FormationSingle-v1``; arguments as :class:`FormationSingleEnv`'s, less
    ``render_mode``)."""

    def __init__(
        self,
        num_envs: int = 1,
        learner: int = 4,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ):
        super().__init__(num_envs, learner, max_episode_steps=max_episode_steps, **kwargs)
