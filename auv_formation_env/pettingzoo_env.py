"""PettingZoo ParallelEnv (and AEC view) of one formation: agents ``auv_1 ... auv_N``.

See :mod:`auv_formation_env.env_core` for the observation table and the reward formula, and the
README's environment page for the arguments.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec

from .checks import is_seed
from .env_core import OBS_BOUND, FormationCore, LazyRendering, RandomizeSpec
from .scenario import generate

__all__ = ["FormationParallelEnv", "parallel_env", "env"]


class FormationParallelEnv(ParallelEnv):
    """One AUV formation with the Parallel API; every AUV is an agent.

    Arguments are those of :class:`~auv_formation_env.env_core.FormationCore` (``scenario``,
    ``control_period``, ``action_mode``, ``residual_authority``, ``controller``, ``estimator``,
    ``reward``, ``terminate_on_exit``, ``randomize``, ``horizon``, ``max_neighbours``) plus
    ``render_mode`` (``None``, ``"rgb_array"`` or ``"human"``). With ``randomize`` holding
    ``n_auv`` choices, each reset draws N and a layered graph (``possible_agents`` is the
    largest N).
    """

    metadata = {
        "name": "auv_formation_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        self._rendering = LazyRendering(render_mode)
        self.render_mode = render_mode
        self._kwargs = dict(kwargs)
        spec = kwargs.get("randomize")
        if spec is True:
            spec = RandomizeSpec()
        self._n_choices = tuple(spec.n_auv) if isinstance(spec, RandomizeSpec) else ()
        if self._n_choices:
            kwargs = {**kwargs, "max_neighbours": kwargs.get("max_neighbours", 2)}
            self._kwargs = kwargs
            n_max = max(self._n_choices)
            self.core = self._make_core(n_max)
        else:
            self.core = FormationCore(num_envs=1, **kwargs)
        self.possible_agents = [f"auv_{i + 1}" for i in range(self.core.n_auv)]
        self.agents: list[str] = []
        self._obs_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=(self.core.obs_dim,), dtype=np.float32
        )
        self._act_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.state_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=(len(self.possible_agents) * 19 + 1,), dtype=np.float32
        )
        self._np_random_seed: int | None = None

    def _make_core(self, n: int) -> FormationCore:
        kw = dict(self._kwargs)
        base = kw.pop("scenario", None)
        from .env_core import resolve_scenario

        base = resolve_scenario(base)
        sc = generate(n, graph="layered", horizon=kw.get("horizon") or base.horizon, dt=base.dt)
        return FormationCore(scenario=sc, num_envs=1, **kw)

    @functools.cache  # noqa: B019 - spaces are fixed per env
    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation space (the table in :mod:`env_core`)."""
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        """``[-1, 1]^3``: residual or direct command normalised to the limits (clipped)."""
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None and not is_seed(seed):
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        # a given seed is the core's seed; otherwise one is drawn from a stream that the last
        # given seed started (reproducible sequences of episodes)
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
            s = int(seed)
        else:
            if not hasattr(self, "_seed_rng"):
                self._seed_rng = np.random.default_rng()
            s = int(self._seed_rng.integers(0, 2**31 - 1))
        if self._n_choices:
            n = int(np.random.default_rng([s, 5]).choice(self._n_choices))
            if n != self.core.n_auv:
                self.core = self._make_core(n)
        obs = self.core.reset(seeds=[s])
        self.agents = [f"auv_{i + 1}" for i in range(self.core.n_auv)]
        self._rendering.reset(self.core)
        return self._split_obs(obs), {a: {} for a in self.agents}

    def _split_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[0, i] for i, a in enumerate(self.agents)}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for unknown or finished agents: {sorted(unknown)}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for agents {missing}")
        act = np.zeros((1, self.core.n_auv, 3))
        for i, a in enumerate(self.agents):
            v = np.asarray(actions[a])
            if v.shape != (3,):
                raise ValueError(f"action of {a} must have shape (3,), got {v.shape}")
            if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
                raise ValueError(f"action of {a} must be numeric, got dtype {v.dtype}")
            act[0, i] = v
        r = self.core.step(act)
        obs = self._split_obs(r.obs)
        rewards = {a: float(r.reward[0, i]) for i, a in enumerate(self.agents)}
        term = bool(r.terminated[0])
        trunc = bool(r.truncated[0])
        terminations = {a: term for a in self.agents}
        truncations = {a: trunc for a in self.agents}
        infos = {
            a: {
                "true_error": r.info["true_error"][0, i],
                "funnel_upper": r.info["funnel_upper"][0, i],
                "funnel_lower": r.info["funnel_lower"][0, i],
                "cost": float(r.info["cost"][0, i]),
                "saturation": float(r.info["saturation"][0, i]),
                "prediction_error": float(r.info["prediction_error"][0, i]),
                "faults_active": int(r.info["faults_active"][0]),
            }
            for i, a in enumerate(self.agents)
        }
        self._rendering.step(self.core)
        if self.render_mode == "human":
            self.render()
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global true state for centralised critics, padded to ``possible_agents``."""
        st = self.core.state()[0]
        out = np.zeros(self.state_space.shape, dtype=np.float32)
        out[: st.size - 1] = st[:-1]
        out[-1] = st[-1]
        return out

    def render(self):
        return self._rendering.render(self.core)

    def close(self) -> None:
        self._rendering.close()


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    """The PettingZoo ParallelEnv (see :class:`FormationParallelEnv`)."""
    return FormationParallelEnv(**kwargs)


def env(**kwargs: Any):
    """The AEC view of :func:`parallel_env` (PettingZoo's conversion)."""
    return parallel_to_aec(FormationParallelEnv(**kwargs))
