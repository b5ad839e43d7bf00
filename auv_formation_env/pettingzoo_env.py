"""PettingZoo ParallelEnv (and AEC view) of one formation: agents ``auv_1 ... auv_N``.

:class:`FormationParallelEnv`'s docstring is the env's manual (action and observation spaces,
rewards, starting state, episode end, arguments, version history: the docs site's page).

**Episode length.** ``horizon`` [s] and ``control_period`` [s] decide it (``horizon /
control_period`` steps, every agent truncated at the last), or ``max_cycles``, PettingZoo's
name for the same number of steps (control periods); giving both is an error unless they agree.

**Infos** (keys :data:`~auv_formation_env.env_core.INFO_KEYS`, the same as the Gymnasium
views'): per agent ``true_error``, ``funnel_upper``, ``funnel_lower`` (``(3,)`` float64 arrays,
m), ``cost``, ``saturation``, ``prediction_error`` (floats), and the formation's ``time``
(float, s), ``diverged`` (bool) and ``faults_active`` (int). At reset the per-period ``cost``
and ``saturation`` are zero and the rest describe the initial state.

**Agents.** All AUVs of a formation end together (termination and truncation are formation
wide), so no agent dies mid-episode; after the final step ``agents`` is empty. With
``randomize`` holding ``n_auv`` choices, ``possible_agents`` is the largest N and the AUVs above
the episode's N are *absent*: never in ``agents`` nor in a step's dicts (PettingZoo's rule: step
dicts hold the agents that acted). The ParallelEnv's reset still returns an observation
(zeros) and an info (every key, zero) for every possible agent, as PettingZoo allows extra keys,
so that toolchains which set up one slot per possible agent at reset (TorchRL's
``PettingZooWrapper``: use ``use_mask=True, done_on_any=False``) find them; ``env.agents`` (or
TorchRL's ``mask``) tells the present ones, and a step ignores actions given for absent agents
(TorchRL sends one per possible agent). The AEC view's reset infos hold the present agents only
(PettingZoo's AEC conversion requires it).

**Bad input.** An action with the wrong shape, a non-numeric dtype, NaN or inf raises a
``ValueError`` naming the agent and never reaches the state (out-of-range values are clipped to
``[-1, 1]``). The AEC view checks each action at the step of the agent that gives it: a refused
action is not buffered and the same agent is still to act, so it steps again with a valid one;
accepted actions are buffered as copies. A seed outside ``[0, 2**62)`` is refused before the
env changes, so the next reset behaves as on a fresh env. An env is stepped by one thread at a
time: a step while another thread's step of the same env runs raises ``RuntimeError`` (it
used to interleave them: 53 steps in a 50-step episode); separate envs step in parallel.
"""

from __future__ import annotations

import inspect
import threading
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from .checks import SEED_RANGE, is_count, is_positive, is_seed
from .env_core import (
    AGENT_INFO_KEYS,
    INFO_KEYS,
    OBS_BOUND,
    STATE_PER_AUV,
    FormationCore,
    LazyRendering,
    NonFiniteAction,
    RandomizeSpec,
)
from .scenario import generate

__all__ = ["FormationParallelEnv", "parallel_env", "env"]

_DEFAULT_PERIOD = inspect.signature(FormationCore).parameters["control_period"].default


def _check_seed(seed: object) -> None:
    """Refuse a reset seed that is not ``None`` or an integer in ``[0, 2**62)``."""
    if seed is not None and not is_seed(seed):
        raise ValueError(f"seed must be {SEED_RANGE} (or None), got {seed!r}")


def _checked_action(agent: str, action: Any) -> np.ndarray:
    """``action`` of ``agent`` as a new ``(3,)`` float64 array; ``ValueError`` naming the agent
    and what is allowed unless it is a finite numeric ``(3,)`` array (values outside ``[-1, 1]``
    are allowed: the core clips them)."""
    allowed = "a finite numeric array of shape (3,)"
    try:
        v = np.asarray(action)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action of {agent} must be {allowed}; got {action!r} ({exc})") from None
    if v.shape != (3,):
        raise ValueError(f"action of {agent} must have shape (3,), got {v.shape}")
    if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
        raise ValueError(f"action of {agent} must be numeric, got dtype {v.dtype}")
    out = v.astype(np.float64)  # a copy: later changes to the caller's array do not reach it
    if not np.isfinite(out).all():
        raise ValueError(
            f"action of {agent} contains NaN or inf ({v.tolist()}); actions must be finite "
            "(values outside [-1, 1] are clipped); it is not applied"
        )
    return out


def _episode_kwargs(kwargs: dict[str, Any], max_cycles: int | None) -> dict[str, Any]:
    """``kwargs`` with ``max_cycles`` turned into the ``horizon`` it means [s]."""
    if max_cycles is None:
        return dict(kwargs)
    if not is_count(max_cycles):
        raise ValueError(
            f"max_cycles must be an integer >= 1 (control periods per episode), got {max_cycles!r}"
        )
    period = kwargs.get("control_period", _DEFAULT_PERIOD)
    if not is_positive(period):
        return dict(kwargs)  # the core names the bad control_period
    horizon = int(max_cycles) * float(period)
    given = kwargs.get("horizon")
    if given is not None and not (
        is_positive(given) and abs(given - horizon) <= 1e-9 * max(1.0, horizon)
    ):
        raise ValueError(
            f"horizon={given!r} s and max_cycles={max_cycles} (x control_period {period:g} s "
            f"= {horizon:g} s) contradict each other; give one of them"
        )
    return {**kwargs, "horizon": horizon}


class FormationParallelEnv(ParallelEnv):
    """One AUV formation with PettingZoo's Parallel API; every AUV is an agent (`auv_1 ... auv_N`).

    Made by `auv_formation_env.parallel_env(**kwargs)` (PettingZoo name `auv_formation_v1`);
    `auv_formation_env.env(**kwargs)` is the AEC view of the same env.

    ## Description

    Each AUV of a formation of underactuated 5-DOF AUVs follows a leader's virtual point at a
    prescribed offset, hearing its neighbours over delayed, lossy acoustic links. Its action is a
    *residual* added to the reference command (PPC + RSIOP, guarded in v1) before the actuator, so
    a zero policy is the reference controller exactly. The observation holds only what the AUV
    knows on board: its own state, its estimates of its neighbours and their messages' ages.
    `env.state()` gives the global true state (time / horizon, then per possible agent a block
    of 20: present flag, pose relative to the leader / 100 m, velocities, true errors over the
    funnel, funnel / g0_large; AUV k's block at the same indices for any N: the table in
    `FormationCore.state`) for centralised critics.

    ## Action Space

    `Box(-1, 1, (3,), float32)` per agent: surge force T1, pitch moment T4 and yaw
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

    `Box(-10, 10, (24 + 8K (1 + H) + 6K O,), float32)` per agent (40 entries in the
    paper's graph: K = 2):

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

    Keys `INFO_KEYS` at reset and at every step: `true_error`, `funnel_upper`, `funnel_lower`
    (`(3,)` [m]), `cost` (1.0 when the true error is on or outside the funnel, for safe RL),
    `saturation` (fraction of the period's steps and channels whose command exceeded a limit),
    `prediction_error` (mean distance [m] between the AUV's estimates of its neighbours and their
    true positions), and for the formation `time` [s], `diverged` (bool) and `faults_active`
    (int). At reset `cost` and `saturation` are 0, the rest describe the initial state.

    With `randomize` holding `n_auv` choices, `possible_agents` is the largest N and the AUVs above
    the episode's N are absent: not in `env.agents` nor in a step's dicts; the reset still gives
    them a zero observation and a zero-filled info (for TorchRL's `PettingZooWrapper`: use
    `use_mask=True, done_on_any=False`), and their actions are ignored.

    ## Starting State

    The scenario's initial states (the paper's: Table 3, at rest). With `randomize`, each reset
    draws a variant of the scenario from its seed (`RandomizeSpec`: delays 0.5-3 s, 0-30 % bursty
    loss, currents 0-3x, a formation shape, and for the PettingZoo env the number of AUVs): the
    virtual points start at the slots of the drawn shape (pitch and yaw zero) plus a uniform
    +-1 m offset per axis (`initial_spread`, inside the funnel's 5.1 m side), or, with
    `shapes=()`, at the scenario's initial positions plus that offset; the velocities are the
    scenario's.

    ## Episode End

    - Truncation after `horizon / control_period` steps (300 s = 3000 steps of 0.1 s by default,
      1500 at `control_period=0.2`).
    - Termination when the formation diverges (non-finite state or a pitch of 90 deg), and, with
      `terminate_on_exit=True`, when any AUV's true error leaves its funnel.

    All AUVs end together (termination and truncation are formation wide); after the final
    step `agents` is empty. `max_cycles=N` ends episodes after N control periods (with a
    disagreeing `horizon` it is an error).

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
    - `max_cycles`: episode length in control periods (PettingZoo's name; default
      `horizon / control_period`).
    - `absent_at_reset`: with a variable N, what reset reports for the absent agents:
      `"zeros"` (default: a zero observation and info for every possible agent, for TorchRL's
      `PettingZooWrapper`) or `"omit"` (the present agents only, for RLlib's
      `ParallelPettingZooEnv`). SuperSuit's vector conversion supports no variable N at all
      (its `MarkovVectorEnv` refuses it): give it a fixed N.

    ## Seeding

    `reset(seed=s)` makes `s` (an integer in `[0, 2**62)`) the formation's seed: the same seed
    gives the same episode bit for bit (observations, rewards, infos). A refused seed raises
    `ValueError` before the env changes.

    ## Version History

    - v1: the residual rides on the guarded reference `ControllerConfig.guarded()` (PPC + RSIOP
      with the pitch envelope, funnel recovery and anti-windup of `controllers.Guards`; see the
      benchmark page), which keeps formations from pitching over where the paper's controller
      does.
      Since 0.2.0 the simulation is one serially compiled body (design notes, issue 29): the
      same seed still gives the same bits (alone, in any batch, on any thread), but not those of
      0.1.0, which differ in the last digits (diverging episodes of the paper's controller can
      diverge at other times). Also since 0.2.0, `state()` starts with the time and gives each
      possible agent a block of 20 numbers (a present flag first) at the same indices for any N
      (it was packed quantity by quantity and padded at the end), and `absent_at_reset="omit"`
      serves RLlib with a variable N.
    - v0: the residual rides on the paper's PPC + RSIOP (`controller=ControllerConfig()`). Since
      0.1.0 the Gymnasium ids carry no `max_episode_steps` (the env truncates itself at its
      horizon, so `horizon` and `control_period` decide the episode length), and reset infos carry
      the step infos' keys.

    The PettingZoo env has no separate v0: `controller=ControllerConfig()` gives v0's reference.
    """

    metadata = {
        "name": "auv_formation_v1",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    #: Whether reset reports every possible agent (module docstring); the AEC view's does not.
    _reset_all_possible = True

    def __init__(
        self,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        absent_at_reset: str = "zeros",
        **kwargs: Any,
    ) -> None:
        if absent_at_reset not in ("zeros", "omit"):
            raise ValueError(
                "absent_at_reset must be 'zeros' (reset reports every possible agent: TorchRL's "
                "PettingZooWrapper) or 'omit' (the present agents only: RLlib's "
                f"ParallelPettingZooEnv), got {absent_at_reset!r}"
            )
        if absent_at_reset == "omit":
            self._reset_all_possible = False
        self._rendering = LazyRendering(render_mode)
        self.render_mode = render_mode
        kwargs = _episode_kwargs(kwargs, max_cycles)
        spec = kwargs.get("randomize")
        if spec is True:
            spec = RandomizeSpec()
        self._n_choices = tuple(spec.n_auv) if isinstance(spec, RandomizeSpec) else ()
        if self._n_choices:
            kwargs = {**kwargs, "max_neighbours": kwargs.get("max_neighbours", 2)}
        self._kwargs = kwargs
        self.core = self._make_core(max(self._n_choices) if self._n_choices else None)
        self._max_cycles = self.core.max_steps
        self._rebuild = False
        self.possible_agents = [f"auv_{i + 1}" for i in range(self.core.n_auv)]
        self._possible = frozenset(self.possible_agents)
        self.agents: list[str] = []
        self._present: frozenset[str] = frozenset()
        self._busy = threading.Lock()  # one step at a time (module docstring)
        self._obs_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, shape=(self.core.obs_dim,), dtype=np.float32
        )
        self._act_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.state_space = spaces.Box(
            -OBS_BOUND,
            OBS_BOUND,
            shape=(1 + len(self.possible_agents) * STATE_PER_AUV,),
            dtype=np.float32,
        )
        self._np_random_seed: int | None = None

    def _make_core(self, n: int | None) -> FormationCore:
        """The core of the scenario (``n`` None) or of a generated layered formation of ``n``."""
        if n is None:
            return FormationCore(num_envs=1, **self._kwargs)
        kw = dict(self._kwargs)
        base = kw.pop("scenario", None)
        from .env_core import resolve_scenario

        base = resolve_scenario(base)
        sc = generate(n, graph="layered", horizon=kw.get("horizon") or base.horizon, dt=base.dt)
        return FormationCore(scenario=sc, num_envs=1, **kw)

    @property
    def max_cycles(self) -> int:
        """Episode length in control periods. Setting it (PettingZoo's API test does) changes
        the horizon from the next reset on."""
        return self._max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        if not is_count(value):
            raise ValueError(
                f"max_cycles must be an integer >= 1 (control periods per episode), got {value!r}"
            )
        if int(value) != self._max_cycles:
            rest = {k: v for k, v in self._kwargs.items() if k != "horizon"}
            self._kwargs = _episode_kwargs(rest, int(value))
            self._max_cycles = int(value)
            self._rebuild = True

    # The same space object on every call (PettingZoo's API test checks identity), held by the
    # env itself: a functools.cache on the method would keep every env alive.
    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation space (the table in :mod:`env_core`)."""
        self._check_agent(agent)
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        """``[-1, 1]^3``: residual or direct command normalised to the limits (clipped)."""
        self._check_agent(agent)
        return self._act_space

    def _check_agent(self, agent: str) -> None:
        if agent not in self.possible_agents:
            raise ValueError(f"unknown agent {agent!r}; the agents are {self.possible_agents}")

    def reset(self, seed: int | None = None, options: dict | None = None):
        _check_seed(seed)  # before anything changes
        # a given seed is the core's seed; otherwise one is drawn from a stream that the last
        # given seed started (reproducible sequences of episodes)
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
            s = int(seed)
        else:
            if not hasattr(self, "_seed_rng"):
                self._seed_rng = np.random.default_rng()
            s = int(self._seed_rng.integers(0, self.core.episode_seed_high))
        if self._n_choices:
            n = int(np.random.default_rng([s, 5]).choice(self._n_choices))
            if n != self.core.n_auv or self._rebuild:
                self.core = self._make_core(n)
        elif self._rebuild:
            self.core = self._make_core(None)
        self._rebuild = False
        obs = self.core.reset(seeds=[s])
        self.agents = [f"auv_{i + 1}" for i in range(self.core.n_auv)]
        self._present = frozenset(self.agents)
        self._rendering.reset(self.core)
        obs_d = self._split_obs(obs)
        infos = self._split_info(self.core.reset_info())
        if self._reset_all_possible:
            for a in self.possible_agents[len(self.agents) :]:
                obs_d[a] = np.zeros(self._obs_space.shape, dtype=np.float32)
                infos[a] = _absent_info()
        return obs_d, infos

    def _split_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.agents, obs[0], strict=False))

    def _split_info(self, info: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
        """Per-agent infos (module docstring) from the core's ``(1, N, ...)`` arrays."""
        t, div = float(info["time"][0]), bool(info["diverged"][0])
        nf = int(info["faults_active"][0])
        rows = zip(
            self.agents,
            info["true_error"][0],
            info["funnel_upper"][0],
            info["funnel_lower"][0],
            info["cost"][0].tolist(),
            info["saturation"][0].tolist(),
            info["prediction_error"][0].tolist(),
            strict=False,
        )
        return {
            a: {
                "true_error": te,
                "funnel_upper": fu,
                "funnel_lower": fl,
                "cost": cost,
                "saturation": sat,
                "prediction_error": pred,
                "time": t,
                "diverged": div,
                "faults_active": nf,
            }
            for a, te, fu, fl, cost, sat, pred in rows
        }

    def step(self, actions: dict[str, Any]):
        if not self._busy.acquire(blocking=False):
            raise RuntimeError(
                "this env is being stepped by another thread: an env is not thread-safe, give "
                "each thread its own (several envs may step at once)"
            )
        try:
            return self._step(actions)
        finally:
            self._busy.release()

    def _step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        agents = self.agents
        if actions.keys() != self._present:
            # actions of absent agents (possible, not in this episode) are ignored: toolchains
            # with one slot per possible agent (TorchRL) send them; other names are an error
            unknown = actions.keys() - self._possible
            if unknown:
                raise ValueError(
                    f"actions for unknown agents {sorted(unknown)}; the agents are {agents}"
                )
            missing = [a for a in agents if a not in actions]
            if missing:
                raise ValueError(f"missing actions for agents {missing}")
        vals = [actions[a] for a in agents]
        act = None
        if all(type(v) is np.ndarray and v.dtype.kind in "fiu" for v in vals):
            try:  # the common case: numeric arrays, stacked at once (the core checks finiteness)
                act = np.array(vals, dtype=np.float64)[None]
            except ValueError:  # ragged shapes
                act = None
        if act is None or act.shape != (1, len(agents), 3):
            act = np.array([_checked_action(a, v) for a, v in zip(agents, vals, strict=True)])
            act = act[None]
        try:
            r = self.core.step(act)  # refuses NaN or inf before anything changes
        except NonFiniteAction:
            for a, v in zip(agents, vals, strict=True):
                _checked_action(a, v)  # raises, naming the agent
            raise
        obs = dict(zip(agents, r.obs[0], strict=True))
        rewards = dict(zip(agents, r.reward[0].tolist(), strict=True))
        term = bool(r.terminated[0])
        trunc = bool(r.truncated[0])
        terminations = dict.fromkeys(self.agents, term)
        truncations = dict.fromkeys(self.agents, trunc)
        infos = self._split_info(r.info)
        if self._rendering.renderer is not None:
            self._rendering.step(self.core)
        if self.render_mode == "human":
            self.render()
        if term or trunc:
            self.agents = []
            self._present = frozenset()
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global true state for centralised critics: one block per possible agent, at the same
        indices for any N (absent agents' blocks are zero; the table in
        :meth:`FormationCore.state <auv_formation_env.env_core.FormationCore.state>`)."""
        return self.core.state(len(self.possible_agents))[0]

    def render(self):
        return self._rendering.render(self.core)

    def close(self) -> None:
        self._rendering.close()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_busy", None)  # a lock does not pickle; a copy gets its own
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._busy = threading.Lock()


def _absent_info() -> dict[str, Any]:
    """The reset info of an absent agent: every key of a present agent's, zero."""
    out: dict[str, Any] = {}
    for k in INFO_KEYS:
        if k in ("true_error", "funnel_upper", "funnel_lower"):
            out[k] = np.zeros(3)
        elif k in AGENT_INFO_KEYS or k == "time":
            out[k] = 0.0
        elif k == "diverged":
            out[k] = False
        else:
            out[k] = 0
    return out


class _AECSource(FormationParallelEnv):
    """The ParallelEnv under the AEC view: its reset reports the present agents only."""

    _reset_all_possible = False


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    """The PettingZoo ParallelEnv (see :class:`FormationParallelEnv`)."""
    return FormationParallelEnv(**kwargs)


class _AECView(parallel_to_aec_wrapper):
    """PettingZoo's conversion of the ParallelEnv to AEC, checking each action at the step of
    the agent that gives it (the conversion only buffers actions and passes them to the parallel
    step at the last agent's turn, so a bad action of ``auv_1`` used to fail at ``auv_4``'s step
    and stay in the buffer, failing every later cycle)."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            # refused before the buffer or the agent selection change: the agent acts again
            action = _checked_action(agent, action)
        super().step(action)


class _OrderEnforcingAEC(OrderEnforcingWrapper):
    """PettingZoo's order enforcement, refusing a bad seed before it marks the env as reset."""

    def reset(self, seed: int | None = None, options: dict | None = None) -> None:
        _check_seed(seed)
        super().reset(seed=seed, options=options)


def env(**kwargs: Any) -> OrderEnforcingWrapper:
    """The AEC view of :func:`parallel_env`: PettingZoo's conversion (``parallel_to_aec``) and
    order enforcement, with each action checked at its agent's step (module docstring)."""
    return _OrderEnforcingAEC(_AECView(_AECSource(**kwargs)))
