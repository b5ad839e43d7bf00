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
        self._over: bool | None = None  # None before the first reset, True after an episode end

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
            seeds = [int(self.np_random.integers(0, self.core.episode_seed_high))]
        else:
            seeds = None
        self._seeded = True
        obs = self.core.reset(seeds=seeds)
        self._over = False
        self._rendering.reset(self.core)
        if self.render_mode == "human":  # Gymnasium's convention: human frames come by themselves
            self.render()
        return self.view.obs(obs)[0], self.view.single_info(self.core.reset_info())

    def step(self, action):
        if self._over is None:
            raise RuntimeError("step() before reset(): call reset() first")
        if self._over:
            raise RuntimeError(
                "step() called on a finished episode (terminated or truncated); call reset()"
            )
        r = self.core.step(self.view.action(np.asarray(action)[None]))
        self._rendering.step(self.core)
        if self.render_mode == "human":
            self.render()
        terminated = bool(r.terminated[0])
        truncated = not terminated and int(self.core.steps[0]) >= self.max_episode_steps
        self._over = terminated or truncated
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
    """Centralised view: one agent controls every AUV of the formation (Gymnasium).

    Id `auv_formation_env/Formation-v1` (v0: `Formation-v0`); `gymnasium.make_vec` with
    `vectorization_mode="vector_entry_point"` gives `FormationVectorEnv`, `num_envs` formations
    in one batched kernel. Use the module-qualified id
    `"auv_formation_env:auv_formation_env/Formation-v1"` wherever the env is made in a fresh
    interpreter (spawn or forkserver workers).

    ## Description

    A formation of N underactuated 5-DOF AUVs follows a leader's virtual point at prescribed
    offsets over delayed, lossy acoustic links. One agent gives every AUV a *residual* added to its
    reference command (PPC + RSIOP, guarded in v1); a zero action is the reference controller
    exactly.

    ## Action Space

    `Box(-1, 1, (N * 3,), float32)`: for AUV `i` (0-based) entries `3 i ... 3 i + 2` are its
    surge force T1, pitch moment T4 and yaw moment T5, each normalised to its limit `u_max`
    (100 N, 50 N m, 25 N m).

    | `action_mode` | command sent to the actuator |
    |---|---|
    | `residual` (default) | `u_ref + a * residual_authority * u_max` (authority 0.2) |
    | `direct` | `a * u_max` |
    | `reference` | `u_ref` (actions ignored: the reference controller through the same interface) |

    Out-of-range actions are clipped to `[-1, 1]`; wrong shapes, non-numeric dtypes, NaN or inf
    raise `ValueError` and never reach the state. A zero residual is the reference controller
    exactly (tested to 1e-9 against the closed-loop runner).

    ## Observation Space

    `Box(-10, 10, (N * D,), float32)` with `D = 24 + 8K (1 + H) + 6K O`: the AUVs' on-board
    observations concatenated, AUV `i`'s (0-based) at entries `i D ... i D + D - 1` (160 entries
    in the paper's formation: N = 4, K = 2, D = 40). Each block:

    | index | quantity | meaning |
    |---|---|---|
    | 0 | `sin(theta)` | sine of the pitch theta |
    | 1 | `cos(theta)` | cosine of the pitch |
    | 2 | `sin(psi)` | sine of the yaw psi |
    | 3 | `cos(psi)` | cosine of the yaw |
    | 4 | `u / 2` | surge velocity u [m/s] (body frame) over 2 m/s |
    | 5-8 | `v, w, q, r` | sway, heave [m/s], pitch and yaw rates [rad/s] (body frame), unscaled |
    | 9-11 | `e / rho` | perceived formation error (19) over the funnel half-width on its side |
    | 12-14 | `upper / g0_large` | funnel upper half-widths (x, y, z) over `g0_large` (5.1 m) |
    | 15-17 | `lower / g0_large` | funnel lower half-widths (x, y, z) over `g0_large` |
    | 18-20 | `W1 / (1 + abs(W1))` | PPC's transformed error `W1` (22), squashed into (-1, 1) |
    | 21-23 | `u_ref / u_max` | the reference controller's command (T1, T4, T5) over the limits |
    | 24-26 + 8k | `p_rel / 10` | slot k: `y_i - y_hat_j - d_ij` (x, y, z) [m] over 10 m |
    | 27-29 + 8k | `v_rel / 2` | slot k: `y_hat_j_dot + d_ij_dot - y_i_dot` [m/s] over 2 m/s |
    | 30 + 8k | `age / 5` | slot k: age of the neighbour's newest message [s] over 5 s |
    | 31 + 8k | `used` | slot k: 1 if the slot holds a neighbour, else 0 |
    | 24 + 8K j + 8k + c | slot history | entry `24 + 8k + c` as it was `j * stride` periods ago |
    | 24 + 8K (1 + H) + 6k + c | slot oracle | slot k: `(y_j - y_hat_j) / 10`, then the rate `/ 2` |

    The slot history rows exist only with `slot_history=H` (0 by default: the observation ends at
    `24 + 8K`): for `j = 1 ... H` and `c = 0 ... 7`, slot k's entry `c` as it was
    `j * slot_history_stride` control periods ago (zeros before the episode's start).
    The slot oracle rows exist only with `oracle_slots=True` (`O = 1`; False and `O = 0` by
    default): the error of the AUV's estimate of neighbour `j`'s virtual point, true minus
    estimated, position over 10 m and velocity over 2 m/s (zeros for a leader slot, which is
    exact, and for an unused slot). No AUV has it on board: it is for an upper reference (what a
    residual could do knowing its estimator's error), not for a policy to ship.

    `e` is the formation error (19) the AUV perceives (x, y, z), from its estimates of its
    neighbours; `rho = upper if e >= 0 else lower`, so inside the funnel `e / rho` is in (-1, 1).
    `y_i` is the AUV's virtual point (3), `y_hat_j` its estimate of neighbour `j`'s (the leader's
    own for a leader slot, whose message age is 0), `d_ij` the desired offset. An unused slot is
    all zeros. Every entry is clipped to `[-10, 10]`. `K` (the number of neighbour slots,
    `k = 0 ... K-1`) is the largest number of neighbours of an AUV in the graph (2 in the paper's:
    AUV4 hears AUV2 and AUV3), or `max_neighbours`; an AUV's slots follow the order of the
    scenario's `[[links]]` into it. The slots hold the kernel's own per-edge errors
    (`Simulation.o_rel`), the values the reference controller used at the same instant, the end of
    the control period.

    ## Rewards

    The mean of the AUVs' rewards.

    Per AUV and control period, on its TRUE formation error `e` at the end of the period (not the
    perceived one), the funnel `(-lower, upper)`, `rho_c = upper_c if e_c >= 0 else lower_c`, and
    its clipped action `a` (zero in `reference` mode):

    ```
    r = - w_error * mean_c min((e_c / rho_c)^2, 4)
        - w_effort * mean_c a_c^2
        - exit_penalty * [e on or outside the funnel on any axis]
        - w_abs * sum_c |e_c|
    ```

    and `r = -10 * exit_penalty` (-100 by default) for every AUV once the formation has diverged
    (non-finite state or a pitch of 90 deg). Weights `RewardConfig(w_error=1, w_effort=0.1,
    exit_penalty=10, w_abs=0, team=0)` (`w_abs` [1/m], the IAE's integrand, is off by default).
    With `team > 0` each AUV gets `(1 - team) r_i + team * mean_j r_j`, the formation's mean
    mixed in (off by default).

    ## Infos

    Every AUV's values (`(N, 3)` and `(N,)` arrays), and `time`, `diverged`, `faults_active`.
    Keys `INFO_KEYS` at reset and at every step: `true_error`, `funnel_upper`, `funnel_lower`
    (`(3,)` [m]), `cost` (1.0 when the true error is on or outside the funnel, for safe RL),
    `saturation` (fraction of the period's steps and channels whose command exceeded a limit),
    `prediction_error` (mean distance [m] between the AUV's estimates of its neighbours and their
    true positions), and for the formation `time` [s], `diverged` (bool) and `faults_active`
    (int). At reset `cost` and `saturation` are 0, the rest describe the initial state.
    The vector env batches them as `SyncVectorEnv` does, with the `"_key"` masks.

    ## Starting State

    The scenario's initial states (the paper's: Table 3, at rest). With `randomize`, each reset
    draws a variant of the scenario from its seed (`RandomizeSpec`: delays 0.5-3 s, 0-30 % bursty
    loss, currents 0-3x, a formation shape): the
    virtual points start at the slots of the drawn shape (pitch and yaw zero) plus a uniform
    +-1 m offset per axis (`initial_spread`, inside the funnel's 5.1 m side), or, with
    `shapes=()`, at the scenario's initial positions plus that offset; the velocities are the
    scenario's.

    ## Episode End

    - Truncation after `horizon / control_period` steps (300 s = 3000 steps of 0.1 s by default,
      1500 at `control_period=0.2`).
    - Termination when the formation diverges (non-finite state or a pitch of 90 deg), and, with
      `terminate_on_exit=True`, when any AUV's true error leaves its funnel.

    `max_episode_steps=N` (Gymnasium's `TimeLimit`, or this class's argument) can only end
    episodes earlier; pass `horizon` for longer ones. The vector env autoresets on the next step,
    as `SyncVectorEnv` does; the single env raises `RuntimeError` on a step before `reset()` or
    after the episode ended (also without Gymnasium's wrappers).

    ## Arguments

    - `scenario`: a `Scenario`, a built-in name (`"paper"`, `"fault_link_outage"`, ...) or a TOML
      path (default `"paper"`).
    - `control_period`: the agent's period [s], a multiple of the scenario's `dt` (default 0.1).
      Physics and the reference controller run at `dt` (0.01 s) inside it.
    - `action_mode`: `"residual"` (default), `"direct"` or `"reference"` (Action Space).
    - `residual_authority`: residual scale, a fraction of each channel's limit, in (0, 1]
      (default 0.2).
    - `controller`: the reference `ControllerConfig` (default `ControllerConfig.guarded()`;
      `ControllerConfig()` is the paper's, v0's).
    - `estimator`: the `EstimatorConfig` (default RSIOP).
    - `reward`: the `RewardConfig` (Rewards).
    - `terminate_on_exit`: end the episode when a true error leaves its funnel (default False).
    - `randomize`: `False` (default), `True` (the defaults of `RandomizeSpec`) or a
      `RandomizeSpec`.
    - `horizon`: episode length [s] (default the scenario's, 300 s).
    - `max_neighbours`: neighbour slots `K` (default the graph's largest in-degree; fewer is
      an error: no neighbour is left out).
    - `faults`: extra `Fault` injections (objects or dicts of their fields, as a scenario file's
      `[[faults]]`), added to the scenario's.
    - `slot_history`, `slot_history_stride`, `oracle_slots`: the observation's optional blocks
      (Observation Space; off by default: the v1 observation).
    - `episode_seed_high`: a reset without a seed draws the next episode's seed from
      `[0, episode_seed_high)` (default `2**31 - 1`; a training keeps out of evaluation seeds so).
    - `render_mode`: `None`, `"rgb_array"` (headless frames) or `"human"` (a window).
    - `max_episode_steps`: end episodes after this many steps if that comes before the horizon.
    - `num_envs`: formations (vector env only).

    ## Seeding

    `reset(seed=s)` makes `s` (an integer in `[0, 2**62)`) the formation's seed: the same seed
    gives the same episode bit for bit (observations, rewards, infos). A refused seed raises
    `ValueError` before the env changes.
    A vector env's `reset(seed=s)` gives formation `b` the seed `s + b`, or takes a list of
    `num_envs` seeds; it equals single envs reset with those seeds, step by step.

    ## Version History

    - v1: the residual rides on the guarded reference `ControllerConfig.guarded()` (PPC + RSIOP
      with the pitch envelope, funnel recovery and anti-windup of `controllers.Guards`; see the
      benchmark page), which keeps formations from pitching over where the paper's controller
      does.
      Since 0.2.0 the simulation is one serially compiled body (design notes, issue 29): the
      same seed still gives the same bits (alone, in any batch, on any thread), but not those of
      0.1.0, which differ in the last digits (diverging episodes of the paper's controller can
      diverge at other times).
    - v0: the residual rides on the paper's PPC + RSIOP (`controller=ControllerConfig()`). Since
      0.1.0 the registered ids carry no `max_episode_steps` (the env truncates itself at its
      horizon, so `horizon` and `control_period` decide the episode length), and reset infos carry
      the step infos' keys.
    """

    def __init__(
        self, render_mode: str | None = None, max_episode_steps: int | None = None, **kwargs: Any
    ) -> None:
        super().__init__(
            None, render_mode=render_mode, max_episode_steps=max_episode_steps, **kwargs
        )


class FormationSingleEnv(_GymBase):
    """One learning AUV (default AUV4), the others on the reference controller (Gymnasium).

    Id `auv_formation_env/FormationSingle-v1` (v0: `FormationSingle-v0`); `gymnasium.make_vec`
    with `vectorization_mode="vector_entry_point"` gives `FormationSingleVectorEnv`, `num_envs`
    formations in one batched kernel. Use the module-qualified id
    `"auv_formation_env:auv_formation_env/FormationSingle-v1"` wherever the env is made in a
    fresh interpreter (spawn or forkserver workers): it imports the package, which registers the
    ids.

    ## Description

    A formation of underactuated 5-DOF AUVs follows a leader's virtual point at prescribed offsets
    over delayed, lossy acoustic links. One AUV, `learner` (default 4: the one with two delayed
    neighbours), learns a *residual* added to its reference command (PPC + RSIOP, guarded in v1);
    the other AUVs run the reference controller (zero residual). A zero action is the reference
    controller exactly.

    ## Action Space

    `Box(-1, 1, (3,), float32)`: the learner's surge force T1, pitch moment T4 and yaw
    moment T5, each normalised to its limit `u_max` (100 N, 50 N m, 25 N m).

    | `action_mode` | command sent to the actuator |
    |---|---|
    | `residual` (default) | `u_ref + a * residual_authority * u_max` (authority 0.2) |
    | `direct` | `a * u_max` |
    | `reference` | `u_ref` (actions ignored: the reference controller through the same interface) |

    Out-of-range actions are clipped to `[-1, 1]`; wrong shapes, non-numeric dtypes, NaN or inf
    raise `ValueError` and never reach the state. A zero residual is the reference controller
    exactly (tested to 1e-9 against the closed-loop runner).

    ## Observation Space

    `Box(-10, 10, (24 + 8K (1 + H) + 6K O,), float32)`: the learner's on-board observation (40
    entries in the paper's graph, K = 2):

    | index | quantity | meaning |
    |---|---|---|
    | 0 | `sin(theta)` | sine of the pitch theta |
    | 1 | `cos(theta)` | cosine of the pitch |
    | 2 | `sin(psi)` | sine of the yaw psi |
    | 3 | `cos(psi)` | cosine of the yaw |
    | 4 | `u / 2` | surge velocity u [m/s] (body frame) over 2 m/s |
    | 5-8 | `v, w, q, r` | sway, heave [m/s], pitch and yaw rates [rad/s] (body frame), unscaled |
    | 9-11 | `e / rho` | perceived formation error (19) over the funnel half-width on its side |
    | 12-14 | `upper / g0_large` | funnel upper half-widths (x, y, z) over `g0_large` (5.1 m) |
    | 15-17 | `lower / g0_large` | funnel lower half-widths (x, y, z) over `g0_large` |
    | 18-20 | `W1 / (1 + abs(W1))` | PPC's transformed error `W1` (22), squashed into (-1, 1) |
    | 21-23 | `u_ref / u_max` | the reference controller's command (T1, T4, T5) over the limits |
    | 24-26 + 8k | `p_rel / 10` | slot k: `y_i - y_hat_j - d_ij` (x, y, z) [m] over 10 m |
    | 27-29 + 8k | `v_rel / 2` | slot k: `y_hat_j_dot + d_ij_dot - y_i_dot` [m/s] over 2 m/s |
    | 30 + 8k | `age / 5` | slot k: age of the neighbour's newest message [s] over 5 s |
    | 31 + 8k | `used` | slot k: 1 if the slot holds a neighbour, else 0 |
    | 24 + 8K j + 8k + c | slot history | entry `24 + 8k + c` as it was `j * stride` periods ago |
    | 24 + 8K (1 + H) + 6k + c | slot oracle | slot k: `(y_j - y_hat_j) / 10`, then the rate `/ 2` |

    The slot history rows exist only with `slot_history=H` (0 by default: the observation ends at
    `24 + 8K`): for `j = 1 ... H` and `c = 0 ... 7`, slot k's entry `c` as it was
    `j * slot_history_stride` control periods ago (zeros before the episode's start).
    The slot oracle rows exist only with `oracle_slots=True` (`O = 1`; False and `O = 0` by
    default): the error of the AUV's estimate of neighbour `j`'s virtual point, true minus
    estimated, position over 10 m and velocity over 2 m/s (zeros for a leader slot, which is
    exact, and for an unused slot). No AUV has it on board: it is for an upper reference (what a
    residual could do knowing its estimator's error), not for a policy to ship.

    `e` is the formation error (19) the AUV perceives (x, y, z), from its estimates of its
    neighbours; `rho = upper if e >= 0 else lower`, so inside the funnel `e / rho` is in (-1, 1).
    `y_i` is the AUV's virtual point (3), `y_hat_j` its estimate of neighbour `j`'s (the leader's
    own for a leader slot, whose message age is 0), `d_ij` the desired offset. An unused slot is
    all zeros. Every entry is clipped to `[-10, 10]`. `K` (the number of neighbour slots,
    `k = 0 ... K-1`) is the largest number of neighbours of an AUV in the graph (2 in the paper's:
    AUV4 hears AUV2 and AUV3), or `max_neighbours`; an AUV's slots follow the order of the
    scenario's `[[links]]` into it. The slots hold the kernel's own per-edge errors
    (`Simulation.o_rel`), the values the reference controller used at the same instant, the end of
    the control period.

    ## Rewards

    The learner's reward.

    Per AUV and control period, on its TRUE formation error `e` at the end of the period (not the
    perceived one), the funnel `(-lower, upper)`, `rho_c = upper_c if e_c >= 0 else lower_c`, and
    its clipped action `a` (zero in `reference` mode):

    ```
    r = - w_error * mean_c min((e_c / rho_c)^2, 4)
        - w_effort * mean_c a_c^2
        - exit_penalty * [e on or outside the funnel on any axis]
        - w_abs * sum_c |e_c|
    ```

    and `r = -10 * exit_penalty` (-100 by default) for every AUV once the formation has diverged
    (non-finite state or a pitch of 90 deg). Weights `RewardConfig(w_error=1, w_effort=0.1,
    exit_penalty=10, w_abs=0, team=0)` (`w_abs` [1/m], the IAE's integrand, is off by default).
    With `team > 0` each AUV gets `(1 - team) r_i + team * mean_j r_j`, the formation's mean
    mixed in (off by default).

    ## Infos

    The learner's values (`true_error` and the funnel as `(3,)` arrays, `cost`,
    `saturation`, `prediction_error` floats), and `time`, `diverged`, `faults_active`.
    Keys `INFO_KEYS` at reset and at every step: `true_error`, `funnel_upper`, `funnel_lower`
    (`(3,)` [m]), `cost` (1.0 when the true error is on or outside the funnel, for safe RL),
    `saturation` (fraction of the period's steps and channels whose command exceeded a limit),
    `prediction_error` (mean distance [m] between the AUV's estimates of its neighbours and their
    true positions), and for the formation `time` [s], `diverged` (bool) and `faults_active`
    (int). At reset `cost` and `saturation` are 0, the rest describe the initial state.
    The vector env batches them as `SyncVectorEnv` does, with the `"_key"` masks.

    ## Starting State

    The scenario's initial states (the paper's: Table 3, at rest). With `randomize`, each reset
    draws a variant of the scenario from its seed (`RandomizeSpec`: delays 0.5-3 s, 0-30 % bursty
    loss, currents 0-3x, a formation shape): the
    virtual points start at the slots of the drawn shape (pitch and yaw zero) plus a uniform
    +-1 m offset per axis (`initial_spread`, inside the funnel's 5.1 m side), or, with
    `shapes=()`, at the scenario's initial positions plus that offset; the velocities are the
    scenario's.

    ## Episode End

    - Truncation after `horizon / control_period` steps (300 s = 3000 steps of 0.1 s by default,
      1500 at `control_period=0.2`).
    - Termination when the formation diverges (non-finite state or a pitch of 90 deg), and, with
      `terminate_on_exit=True`, when any AUV's true error leaves its funnel.

    `max_episode_steps=N` (Gymnasium's `TimeLimit`, or this class's argument) can only end
    episodes earlier; pass `horizon` for longer ones. The vector env autoresets on the next step,
    as `SyncVectorEnv` does; the single env raises `RuntimeError` on a step before `reset()` or
    after the episode ended (also without Gymnasium's wrappers).

    ## Arguments

    - `learner`: the learning AUV, 1-based (default 4).
    - `scenario`: a `Scenario`, a built-in name (`"paper"`, `"fault_link_outage"`, ...) or a TOML
      path (default `"paper"`).
    - `control_period`: the agent's period [s], a multiple of the scenario's `dt` (default 0.1).
      Physics and the reference controller run at `dt` (0.01 s) inside it.
    - `action_mode`: `"residual"` (default), `"direct"` or `"reference"` (Action Space).
    - `residual_authority`: residual scale, a fraction of each channel's limit, in (0, 1]
      (default 0.2).
    - `controller`: the reference `ControllerConfig` (default `ControllerConfig.guarded()`;
      `ControllerConfig()` is the paper's, v0's).
    - `estimator`: the `EstimatorConfig` (default RSIOP).
    - `reward`: the `RewardConfig` (Rewards).
    - `terminate_on_exit`: end the episode when a true error leaves its funnel (default False).
    - `randomize`: `False` (default), `True` (the defaults of `RandomizeSpec`) or a
      `RandomizeSpec`.
    - `horizon`: episode length [s] (default the scenario's, 300 s).
    - `max_neighbours`: neighbour slots `K` (default the graph's largest in-degree; fewer is
      an error: no neighbour is left out).
    - `faults`: extra `Fault` injections (objects or dicts of their fields, as a scenario file's
      `[[faults]]`), added to the scenario's.
    - `slot_history`, `slot_history_stride`, `oracle_slots`: the observation's optional blocks
      (Observation Space; off by default: the v1 observation).
    - `episode_seed_high`: a reset without a seed draws the next episode's seed from
      `[0, episode_seed_high)` (default `2**31 - 1`; a training keeps out of evaluation seeds so).
    - `render_mode`: `None`, `"rgb_array"` (headless frames) or `"human"` (a window).
    - `max_episode_steps`: end episodes after this many steps if that comes before the horizon.
    - `num_envs`: formations (vector env only).

    ## Seeding

    `reset(seed=s)` makes `s` (an integer in `[0, 2**62)`) the formation's seed: the same seed
    gives the same episode bit for bit (observations, rewards, infos). A refused seed raises
    `ValueError` before the env changes.
    A vector env's `reset(seed=s)` gives formation `b` the seed `s + b`, or takes a list of
    `num_envs` seeds; it equals single envs reset with those seeds, step by step.

    ## Version History

    - v1: the residual rides on the guarded reference `ControllerConfig.guarded()` (PPC + RSIOP
      with the pitch envelope, funnel recovery and anti-windup of `controllers.Guards`; see the
      benchmark page), which keeps formations from pitching over where the paper's controller
      does.
      Since 0.2.0 the simulation is one serially compiled body (design notes, issue 29): the
      same seed still gives the same bits (alone, in any batch, on any thread), but not those of
      0.1.0, which differ in the last digits (diverging episodes of the paper's controller can
      diverge at other times).
    - v0: the residual rides on the paper's PPC + RSIOP (`controller=ControllerConfig()`). Since
      0.1.0 the registered ids carry no `max_episode_steps` (the env truncates itself at its
      horizon, so `horizon` and `control_period` decide the episode length), and reset infos carry
      the step infos' keys.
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
