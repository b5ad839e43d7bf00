"""The RL layer over the batched core, shared by the PettingZoo, Gymnasium and vector envs.

:class:`FormationCore` holds one :class:`~auv_formation_env.core.Simulation` of ``B``
formations and turns it into agent observations, rewards, terminations and infos, all as
``(B, N, ...)`` arrays. It imports neither gymnasium nor pettingzoo: the adapters only map names
and spaces, so "vector equals single" and "zero residual equals the reference controller" hold
by construction.

Observation of AUV ``i`` (float32, every entry clipped to ``[-OBS_BOUND, OBS_BOUND]``): only
what the AUV knows on board (its own state, its estimates of its neighbours, their messages'
ages), ``OWN + SLOT * K`` entries. The table of its entries and the reward formula are in the env
classes' docstrings (:class:`~auv_formation_env.pettingzoo_env.FormationParallelEnv`,
:class:`~auv_formation_env.gym_env.FormationSingleEnv`,
:class:`~auv_formation_env.gym_env.FormationEnv`), the docs site's env pages; ``tests/test_docs.py``
holds :func:`_observe` and :func:`_rewards` to them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from .actuators import ACT_UMAX
from .checks import is_count, is_nonnegative, is_positive, is_seed, whole_steps
from .controllers import LO, UP, ControllerConfig
from .core import Simulation
from .dynamics import IX_PSI, IX_THETA, IX_U, IX_V, IX_X, IX_Z, N_STATE, P_ELL
from .estimators import EstimatorConfig
from .faults import F_END, F_KIND, F_START, FK_NONE
from .formation import TR_POS, TR_VEL, references
from .kernel import MODE_DIRECT, MODE_RESIDUAL, MODES
from .kernel_options import Held, hold
from .layout import A_SAT
from .randomize import (  # noqa: F401 - re-exported: the adapters' and users' import path
    BURST_MAX_RATE,
    BURST_P_BAD_GOOD,
    RandomizeSpec,
    draw_scenario,
)
from .scenario import Scenario, ScenarioError, builtin, load
from .virtual_point import point, point_rate

__all__ = [
    "FormationCore",
    "RewardConfig",
    "RandomizeSpec",
    "ACTION_MODES",
    "OBS_BOUND",
    "INFO_KEYS",
    "AGENT_INFO_KEYS",
]

#: Action modes: the core's one table (:data:`~auv_formation_env.core.MODES`, name -> code).
ACTION_MODES = MODES
OBS_BOUND = 10.0
#: Layout of an observation (the env classes' tables, held to the code by tests/test_docs.py):
#: the AUV's own part, offsets of its blocks and its length ``OWN``; then ``K`` neighbour slots
#: of ``SLOT`` numbers, offsets within a slot.
OB_TRIG, OB_U, OB_NU, OB_ERR, OB_UP, OB_LO, OB_W1, OB_UREF = 0, 4, 5, 9, 12, 15, 18, 21
OWN = 24
SL_POS, SL_VEL, SL_AGE, SL_USED = 0, 3, 6, 7
SLOT = 8
#: The length of a slot's oracle block (``FormationCore(oracle_slots=True)``): the error of
#: the AUV's estimate of that neighbour's virtual point, position (3) then velocity (3).
SLOT_ORACLE = 6
#: Layout of :meth:`FormationCore.state` (the table in its docstring): the time first, then one
#: block of ``STATE_PER_AUV`` numbers per AUV, AUV ``k``'s at ``ST_AUV + STATE_PER_AUV * k``
#: whatever N is; offsets within a block: present flag, true state (positions relative to the
#: leader), true errors over the funnel, the funnel's half-widths (upper, lower per axis).
ST_TIME, ST_AUV = 0, 1
SB_PRESENT, SB_X, SB_ERR, SB_FUN = 0, 1, 1 + N_STATE, 4 + N_STATE
STATE_PER_AUV = SB_FUN + 3 * 2


def obs_slots(obs_dim: int, slot_history: int = 0, oracle_slots: bool = False) -> int | None:
    """The number of neighbour slots ``K`` of an observation of length ``obs_dim = OWN + K
    (SLOT (1 + slot_history) + SLOT_ORACLE oracle_slots)`` (``K >= 1``); None when no ``K``
    fits."""
    k, r = divmod(obs_dim - OWN, SLOT * (1 + slot_history) + SLOT_ORACLE * bool(oracle_slots))
    return k if r == 0 and k >= 1 else None


#: Bounds of ``FormationCore``'s slot history: past blocks, and control periods between two.
MAX_SLOT_HISTORY, MAX_SLOT_HISTORY_STRIDE = 64, 10_000
#: Largest memory the slot history of one ``FormationCore`` may keep [bytes].
MAX_HISTORY_BYTES = 2**30


#: Infos of one AUV: true error (19) and the funnel's half-widths, each (3,) [m], at the end of the
#: period; ``cost`` 1.0 when the true error is on or outside the funnel then, else 0.0;
#: ``saturation``, the fraction of saturated channel-steps in the period; ``prediction_error``,
#: the mean distance [m] between the AUV's estimates of its neighbours and their true positions.
AGENT_INFO_KEYS = (
    "true_error",
    "funnel_upper",
    "funnel_lower",
    "cost",
    "saturation",
    "prediction_error",
)
#: Every info key: those of :data:`AGENT_INFO_KEYS` and, for the whole formation, ``time`` [s],
#: ``diverged`` (the simulation stopped: non-finite state or pitch at +-pi/2) and
#: ``faults_active`` (the number of faults active now).
INFO_KEYS = (*AGENT_INFO_KEYS, "time", "diverged", "faults_active")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward (module docstring).

    Attributes:
        w_error: weight of the funnel-normalised squared error, >= 0.
        w_effort: weight of the squared normalised action (residual effort), >= 0.
        exit_penalty: penalty when the true error is on or outside the funnel, >= 0.
        w_abs: weight of the sum over the three axes of the absolute true error [1/m], >= 0:
            the integrand of the benchmark's IAE, unnormalised and unclipped, so that it still
            ranks errors far outside the funnel (where the first term is clipped) and during
            the wide-funnel transient (where it is small). 0 by default (the v0 and v1 envs'
            reward).
        team: share of the formation's mean reward in each AUV's, in ``[0, 1]``:
            ``r_i <- (1 - team) r_i + team * mean_j r_j`` over the formation's AUVs (a
            cooperative credit: an AUV upstream in the graph is paid for the errors it causes
            downstream). 0 by default (each AUV's own reward, the v0 and v1 envs').
    """

    w_error: float = 1.0
    w_effort: float = 0.1
    exit_penalty: float = 10.0
    w_abs: float = 0.0
    team: float = 0.0

    def __post_init__(self) -> None:
        for name in ("w_error", "w_effort", "exit_penalty", "w_abs"):
            v = getattr(self, name)
            if not is_nonnegative(v):
                raise ValueError(f"reward '{name}' must be a finite number >= 0, got {v!r}")
        if not (is_nonnegative(self.team) and self.team <= 1.0):
            raise ValueError(f"reward 'team' must be a number in [0, 1], got {self.team!r}")


def resolve_scenario(scenario: Scenario | str | Path | None) -> Scenario:
    """A :class:`Scenario` from an object, a built-in name, a file path, or ``None`` (paper)."""
    if scenario is None:
        return builtin("paper")
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, (str, Path)):
        if str(scenario) == "paper":
            return builtin("paper")
        return load(scenario)
    raise ScenarioError(
        "scenario must be a Scenario, a built-in name or a TOML path, "
        f"got {type(scenario).__name__}"
    )


@nb.njit(cache=True)
def _observe(
    x, seen, fun, w1, uref, age, act, rel, auv_ptr, auv_edges, edge_send, edge_link, g0l, n_slots,
    obs,
):  # fmt: skip
    """Observations (module docstring) into ``obs (B, N, obs_dim)`` float32. The neighbour slots
    come from the kernel's per-edge ``rel (B, E, 6)`` of the same phase A (the very values its
    controllers used), so nothing is evaluated twice."""
    n_b, n_auv = x.shape[0], x.shape[1]
    bound = OBS_BOUND
    o = np.empty(obs.shape[2])
    for b in range(n_b):
        for i in range(n_auv):
            o[:] = 0.0
            th, ps = x[b, i, IX_THETA], x[b, i, IX_PSI]
            o[OB_TRIG] = math.sin(th)
            o[OB_TRIG + 1] = math.cos(th)
            o[OB_TRIG + 2] = math.sin(ps)
            o[OB_TRIG + 3] = math.cos(ps)
            o[OB_U] = x[b, i, IX_U] / 2.0
            for c in range(4):  # v, w, q, r
                o[OB_NU + c] = x[b, i, IX_V + c]
            for c in range(3):
                e = seen[b, i, c]
                rho = fun[b, i, c, UP] if e >= 0.0 else fun[b, i, c, LO]
                o[OB_ERR + c] = e / rho
                o[OB_UP + c] = fun[b, i, c, UP] / g0l
                o[OB_LO + c] = fun[b, i, c, LO] / g0l
                o[OB_W1 + c] = w1[b, i, c] / (1.0 + abs(w1[b, i, c]))
                o[OB_UREF + c] = uref[b, i, c] / act[b, i, ACT_UMAX + c]
            slot = 0
            for qq in range(auv_ptr[i], auv_ptr[i + 1]):
                if slot >= n_slots:
                    break
                ed = auv_edges[qq]
                base = OWN + SLOT * slot
                for c in range(3):
                    o[base + SL_POS + c] = rel[b, ed, TR_POS + c] / 10.0
                    o[base + SL_VEL + c] = rel[b, ed, TR_VEL + c] / 2.0
                o[base + SL_AGE] = age[b, edge_link[ed]] / 5.0 if edge_send[ed] >= 0 else 0.0
                o[base + SL_USED] = 1.0
                slot += 1
            for c in range(o.shape[0]):
                obs[b, i, c] = min(max(o[c], -bound), bound)


@nb.njit(cache=True, inline="always")
def _saturated(acc, b, i):
    """AUV ``i``'s count of saturated channel-steps so far (the three inputs together)."""
    return acc[b, i, A_SAT] + acc[b, i, A_SAT + 1] + acc[b, i, A_SAT + 2]


@nb.njit(cache=True)
def _apply_action(a, mode, authority, u_max, last, u_ext, acc, sat0):
    """Clip the action ``a (B, N, 3)`` to ``[-1, 1]`` into ``last`` and scale it into the
    simulation's external input ``u_ext`` (``mode``, a :data:`ACTION_MODES` code: residual
    ``a * authority * u_max``, direct ``a * u_max``, reference zero); ``sat0 (B, N)`` gets the
    saturation counters
    before the step. Returns False, writing nothing, when ``a`` holds NaN or inf."""
    n_b, n_auv = a.shape[0], a.shape[1]
    for b in range(n_b):
        for i in range(n_auv):
            for c in range(3):
                if not math.isfinite(float(a[b, i, c])):
                    return False
    for b in range(n_b):
        for i in range(n_auv):
            for c in range(3):
                v = min(max(float(a[b, i, c]), -1.0), 1.0)
                if mode == MODE_RESIDUAL:
                    last[b, i, c] = v
                    u_ext[b, i, c] = v * authority * u_max[b, i, c]
                elif mode == MODE_DIRECT:
                    last[b, i, c] = v
                    u_ext[b, i, c] = v * u_max[b, i, c]
                else:
                    last[b, i, c] = 0.0
                    u_ext[b, i, c] = 0.0
            sat0[b, i] = _saturated(acc, b, i)
    return True


@nb.njit(cache=True)
def _rewards(
    err, fun, status, action, x, est, link_send, link_recv, w_e, w_a, w_x, w_abs, rew, out, pred
):
    """Reward (module docstring), funnel-exit flags and mean position-prediction error of each
    AUV's incoming links, in one pass: ``rew, pred (B, N)`` float, ``out (B, N)`` bool."""
    n_b, n_auv = err.shape[0], err.shape[1]
    n_links = link_send.shape[0]
    cnt = np.zeros(n_auv)
    for lk in range(n_links):
        cnt[link_recv[lk]] += 1.0
    for b in range(n_b):
        for i in range(n_auv):
            ec = 0.0
            ea = 0.0
            eabs = 0.0
            outside = False
            for c in range(3):
                e = err[b, i, c]
                up, lo = fun[b, i, c, 0], fun[b, i, c, 1]
                if e >= up or e <= -lo:
                    outside = True
                z = e / (up if e >= 0.0 else lo)
                ec += min(z * z, 4.0)
                eabs += abs(e)
                ea += action[b, i, c] * action[b, i, c]
            out[b, i] = outside
            r = -w_e * (ec / 3.0) - w_a * (ea / 3.0) - w_x * (1.0 if outside else 0.0)
            if w_abs != 0.0:  # (a zero weight leaves the v0/v1 reward's bits untouched)
                r -= w_abs * eabs
            rew[b, i] = -w_x * 10.0 if status[b] >= 0 else r
            pred[b, i] = 0.0
        for lk in range(n_links):
            j, ir = link_send[lk], link_recv[lk]
            d = 0.0
            for c in range(3):
                d += (est[b, lk, c] - x[b, j, c]) ** 2
            pred[b, ir] += math.sqrt(d)
        for i in range(n_auv):
            pred[b, i] /= max(cnt[i], 1.0)


@nb.njit(cache=True)
def _active_faults(faults, step_index, dt, n_faults):
    """Number of faults active now in each formation into ``n_faults (B,)``: a fault of
    ``faults (B, F, 6)`` (see :mod:`faults`; kind < 0 is an empty slot) is active on
    ``[start, end)``."""
    for b in range(faults.shape[0]):
        t = step_index[b] * dt
        cnt = 0
        for f in range(faults.shape[1]):
            if faults[b, f, F_KIND] != FK_NONE and faults[b, f, F_START] <= t < faults[b, f, F_END]:
                cnt += 1
        n_faults[b] = cnt


@nb.njit(cache=True)
def _step_stats(acc, sat0, n_sub, faults, step_index, dt, sat, n_faults):
    """Fraction of saturated channel-steps of the period ``sat (B, N)`` (counters since
    ``sat0``) and the number of faults active now ``n_faults (B,)``."""
    for b in range(acc.shape[0]):
        for i in range(acc.shape[1]):
            sat[b, i] = (_saturated(acc, b, i) - sat0[b, i]) / (3 * n_sub)
    _active_faults(faults, step_index, dt, n_faults)


@nb.njit(cache=True)
def _finish_step(
    held, sat0, g0l, n_slots, w_e, w_a, w_x, w_abs, n_sub, dt, max_steps, term_on_exit, obs_dim
):
    """Everything :meth:`FormationCore.step` reports after the kernel ran, in one compiled call
    (one dispatch instead of three, no numpy temporaries, and the arrays of ``held.static``,
    :meth:`FormationCore._held_arrays`, unboxed as one): the step counters ``steps (B,)``
    advance by one, and it returns new arrays ``obs (B, N, obs_dim)`` float32 (:func:`_observe`),
    ``reward``, ``cost``, ``prediction_error`` and ``saturation`` ``(B, N)`` (:func:`_rewards`,
    :func:`_step_stats`), ``faults_active (B,)`` int64, ``terminated``, ``truncated`` and
    ``diverged (B,)`` bool, and copies of the true error and the funnel's two sides
    ``(B, N, 3)`` [m]."""
    (
        x, seen, fun, w1, uref, age, act, rel, auv_ptr, auv_edges, edge_send, edge_link, err,
        status, last, est, link_send, link_recv, acc, faults, step_index, steps,
    ) = held.static  # fmt: skip
    n_b, n_auv = x.shape[0], x.shape[1]
    obs = np.empty((n_b, n_auv, obs_dim), dtype=np.float32)
    _observe(
        x, seen, fun, w1, uref, age, act, rel, auv_ptr, auv_edges, edge_send, edge_link, g0l,
        n_slots, obs,
    )  # fmt: skip
    rew = np.empty((n_b, n_auv))
    outside = np.empty((n_b, n_auv), dtype=np.bool_)
    pred = np.empty((n_b, n_auv))
    _rewards(
        err, fun, status, last, x, est, link_send, link_recv, w_e, w_a, w_x, w_abs, rew, outside,
        pred,
    )  # fmt: skip
    sat = np.empty((n_b, n_auv))
    n_faults = np.empty(n_b, dtype=np.int64)
    _step_stats(acc, sat0, n_sub, faults, step_index, dt, sat, n_faults)
    cost = np.empty((n_b, n_auv))
    terminated = np.empty(n_b, dtype=np.bool_)
    truncated = np.empty(n_b, dtype=np.bool_)
    diverged = np.empty(n_b, dtype=np.bool_)
    te = np.empty((n_b, n_auv, 3))
    fu = np.empty((n_b, n_auv, 3))
    fl = np.empty((n_b, n_auv, 3))
    for b in range(n_b):
        steps[b] += 1
        diverged[b] = status[b] >= 0
        term = diverged[b]
        for i in range(n_auv):
            cost[b, i] = 1.0 if outside[b, i] else 0.0
            if term_on_exit and outside[b, i]:
                term = True
            for c in range(3):
                te[b, i, c] = err[b, i, c]
                fu[b, i, c] = fun[b, i, c, UP]
                fl[b, i, c] = fun[b, i, c, LO]
        terminated[b] = term
        truncated[b] = steps[b] >= max_steps and not term
    return obs, rew, cost, pred, sat, n_faults, terminated, truncated, diverged, te, fu, fl


@nb.njit(cache=True)
def _leader_points(lead_tab, off_tab, dist_tab, leadsig, osig, step_index, dt, out):
    """The leader's point of each formation now into ``out (B, 3)`` [m]: the kernel's own
    reference (:func:`~auv_formation_env.formation.references`) at ``t = step_index * dt``."""
    n_tab = max(lead_tab.shape[0], off_tab.shape[0], dist_tab.shape[0])
    y0, y0d, offv = np.empty(3), np.empty(3), np.empty((osig.shape[1], 6))
    for b in range(step_index.shape[0]):
        k = step_index[b]
        references(lead_tab, off_tab, leadsig, osig, b, min(k, n_tab - 1), k * dt, y0, y0d, offv)
        for c in range(3):
            out[b, c] = y0[c]


class NonFiniteAction(ValueError):
    """An action holding NaN or inf (refused before it reaches the state)."""


@dataclass
class StepResult:
    """Arrays of one :meth:`FormationCore.step` (``B`` formations, ``N`` agents)."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


#: Upper bound (excluded) of the episode seeds a reset without seeds draws, by default.
DEFAULT_SEED_HIGH = 2**31 - 1


class FormationCore:
    """B formations as multi-agent RL environments (the adapters' shared engine).

    Args:
        scenario: a :class:`Scenario`, a built-in name (``"paper"``) or a TOML path.
        num_envs: number of formations ``B``.
        control_period: agent period [s], a multiple of the scenario's ``dt`` (default 0.1 s).
        action_mode: ``"residual"`` (default), ``"direct"`` or ``"reference"``.
        residual_authority: residual scale as a fraction of each channel's limit, in (0, 1].
        controller, estimator: the reference controller (default: the guarded reference,
            :meth:`ControllerConfig.guarded`; ``ControllerConfig()`` is the paper's) and the
            estimator (default: RSIOP).
        reward: the reward weights.
        terminate_on_exit: end an episode when any AUV's true error leaves the funnel.
        randomize: ``None``/``False``, ``True`` (defaults of :class:`RandomizeSpec`) or a spec.
        horizon: episode length [s] (default the scenario's); episodes truncate there.
        max_neighbours: neighbour slots ``K`` in the observation, at least the graph's largest
            in-degree (fewer is a ``ValueError``: no neighbour is left out; default: the largest
            in-degree).
        faults: extra :class:`~auv_formation_env.faults.Fault` injections (objects or dicts of
            their fields, as in a scenario file's ``[[faults]]``), added to the scenario's.
        slot_history: ``H >= 0``: the observation also holds every neighbour slot's block as
            it was ``j * slot_history_stride`` control periods ago, ``j = 1 ... H`` (zeros
            before the episode's start; the env classes' tables). 0 (the default): the v1
            observation.
        slot_history_stride: control periods between two blocks of the history (default 10:
            1 s at the default period).
        oracle_slots: the observation also ends with, per neighbour slot, the error of the
            AUV's estimate of that neighbour's virtual point (true minus estimated position and
            velocity; zeros for the leader, which is exact, and for an unused slot; the env
            classes' tables). No AUV has it on board: it is an upper reference for what a
            policy could do with perfect knowledge of its estimator's error. False (the
            default): the v1 observation.
        episode_seed_high: a reset without seeds draws each formation's next episode seed
            from ``[0, episode_seed_high)`` of its own stream (default ``2**31 - 1``, the
            range of every run before it existed). A training keeps its episodes out of an
            evaluation's seed range with it (``baselines.train --tier``: below the
            validation seeds).
    """

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        num_envs: int = 1,
        control_period: float = 0.1,
        action_mode: str = "residual",
        residual_authority: float = 0.2,
        controller: ControllerConfig | None = None,
        estimator: EstimatorConfig | None = None,
        reward: RewardConfig | None = None,
        terminate_on_exit: bool = False,
        randomize: bool | RandomizeSpec | None = None,
        horizon: float | None = None,
        max_neighbours: int | None = None,
        faults: Sequence[Any] | None = None,
        episode_seed_high: int = DEFAULT_SEED_HIGH,
        slot_history: int = 0,
        slot_history_stride: int = 10,
        oracle_slots: bool = False,
    ) -> None:
        if not is_count(slot_history, 0) or slot_history > MAX_SLOT_HISTORY:
            raise ValueError(
                f"slot_history must be an integer in [0, {MAX_SLOT_HISTORY}] (past slot blocks), "
                f"got {slot_history!r}"
            )
        if not is_count(slot_history_stride) or slot_history_stride > MAX_SLOT_HISTORY_STRIDE:
            raise ValueError(
                f"slot_history_stride must be an integer in [1, {MAX_SLOT_HISTORY_STRIDE}] "
                f"(control periods), got {slot_history_stride!r}"
            )
        self.slot_history = int(slot_history)
        self.slot_history_stride = int(slot_history_stride)
        if not isinstance(oracle_slots, (bool, np.bool_)):
            raise ValueError(f"oracle_slots must be True or False, got {oracle_slots!r}")
        self.oracle_slots = bool(oracle_slots)
        if not (is_seed(episode_seed_high) and episode_seed_high >= 1):
            raise ValueError(
                f"episode_seed_high must be an integer in [1, 2**62), got {episode_seed_high!r}"
            )
        self.episode_seed_high = int(episode_seed_high)
        base = resolve_scenario(scenario)
        if faults is not None:
            from .faults import Fault

            try:
                fl = tuple(f if isinstance(f, Fault) else Fault(**dict(f)) for f in faults)
            except TypeError as exc:
                raise ValueError(
                    f"faults: each entry is a Fault or its fields as a dict ({exc})"
                ) from exc
            base = base.replace(faults=base.faults + fl)
        if horizon is not None:
            if not is_positive(horizon):
                raise ValueError(f"horizon must be a number > 0 [s], got {horizon!r}")
            base = base.replace(horizon=float(horizon))
        if not is_count(num_envs):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if action_mode not in ACTION_MODES:
            raise ValueError(
                f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}"
            )
        if not is_positive(control_period):
            raise ValueError(
                f"control_period must be a finite number > 0 [s], got {control_period!r}"
            )
        n_sub = whole_steps(control_period, base.dt)
        if n_sub is None:
            raise ValueError(
                f"control_period {control_period} s must be a multiple of the scenario's dt "
                f"{base.dt} s"
            )
        if base.horizon < n_sub * base.dt - 1e-9:
            raise ValueError(
                f"horizon {base.horizon} s is shorter than one control period {n_sub * base.dt} s"
            )
        if not (isinstance(residual_authority, (int, float)) and 0 < residual_authority <= 1):
            raise ValueError(f"residual_authority must be in (0, 1], got {residual_authority!r}")
        if randomize is True:
            randomize = RandomizeSpec()
        elif randomize is False:
            randomize = None
        if randomize is not None and not isinstance(randomize, RandomizeSpec):
            raise ValueError("randomize must be None, a bool or a RandomizeSpec")
        self.base = base
        self.spec = randomize
        self.num_envs = int(num_envs)
        self.n_sub = n_sub
        self.control_period = n_sub * base.dt
        self.action_mode = action_mode
        self.residual_authority = float(residual_authority)
        # v1 default: the guarded reference (ControllerConfig() is the paper's, v0's)
        self.controller = ControllerConfig.guarded() if controller is None else controller
        self.estimator = EstimatorConfig() if estimator is None else estimator
        self.reward_config = RewardConfig() if reward is None else reward
        self.terminate_on_exit = bool(terminate_on_exit)
        self.horizon = base.horizon
        self.max_steps = int(round(base.horizon / self.control_period))
        degree = int(np.max(np.diff(self._ptr(base)))) if base.n_auv else 1
        if max_neighbours is not None and not is_count(max_neighbours):
            raise ValueError(f"max_neighbours must be an integer >= 1, got {max_neighbours!r}")
        if max_neighbours is not None and int(max_neighbours) < degree:
            counts = np.diff(self._ptr(base))
            i = int(np.argmax(counts))
            raise ValueError(
                f"max_neighbours={max_neighbours}, but AUV {i + 1} hears {int(counts[i])} "
                f"neighbours in this scenario's graph: its observation would leave some out; give "
                f"max_neighbours >= {degree} (a policy trained with fewer neighbour slots does "
                "not fit this scenario)"
            )
        self.n_slots = degree if max_neighbours is None else int(max_neighbours)
        #: the v1 observation's length; the history's blocks follow it
        self.obs_base = OWN + SLOT * self.n_slots
        self.obs_dim = (
            self.obs_base
            + self.slot_history * SLOT * self.n_slots
            + self.oracle_slots * SLOT_ORACLE * self.n_slots
        )
        mode = action_mode
        scs = [base] * self.num_envs
        buffer = None
        if self.spec is not None:
            rng = np.random.default_rng(0)
            scs = [draw_scenario(base, self.spec, rng) for _ in range(self.num_envs)]
            bounds = [base.links[e].delay.bound for e in range(len(base.links)) if base.links[e]]
            buffer = max([self.spec.max_delay, *bounds])
        self.sim = Simulation(
            scs,
            controller=self.controller,
            estimator=self.estimator,
            mode=mode,
            max_steps=self.max_steps * n_sub + n_sub,
            buffer_delay=buffer,
        )
        self.n_auv = self.sim.n_auv
        self.u_max = self.sim.act[..., :3].copy()  # (B, N, 3)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._last_action = np.zeros((self.num_envs, self.n_auv, 3))
        self._rngs = [np.random.default_rng(i) for i in range(self.num_envs)]
        self._held: Held | None = None  # the arrays _finish_step reads (on the first step)
        # the slot blocks of the last slot_history * stride periods and now, a ring: entry
        # _ring_at is now, entry (_ring_at - j * stride) % length is j * stride periods ago
        n_ring = self.slot_history * self.slot_history_stride + 1 if self.slot_history else 0
        ring_bytes = 4 * n_ring * self.num_envs * self.n_auv * SLOT * self.n_slots
        if ring_bytes > MAX_HISTORY_BYTES:
            raise ValueError(
                f"slot_history={self.slot_history} x slot_history_stride="
                f"{self.slot_history_stride} periods of {self.num_envs} formations of "
                f"{self.n_auv} AUVs would keep {ring_bytes / 2**30:.1f} GiB of slot history (at "
                f"most {MAX_HISTORY_BYTES / 2**30:.0f} GiB): use fewer or sparser blocks"
            )
        self._ring = np.zeros((n_ring, self.num_envs, self.n_auv, SLOT * self.n_slots), np.float32)
        self._ring_at = 0

    @staticmethod
    def _ptr(sc: Scenario) -> np.ndarray:
        counts = np.zeros(sc.n_auv + 1, dtype=np.int64)
        for i, _ in sc.graph.edges:
            counts[i] += 1
        return np.concatenate([[0], np.cumsum(counts[1:])])

    # ------------------------------------------------------------------------------ API

    def reset(self, seeds: Sequence[int] | None = None, only: np.ndarray | None = None):
        """Restart formations (all, or the boolean mask ``only``) and return all observations.

        ``seeds`` holds one integer in ``[0, 2**62)`` per restarted formation; ``None`` draws
        them from the formations' own seeded streams (so repeated resets differ but stay
        reproducible). Bad arguments raise ``ValueError`` before anything changes.
        """
        if only is None:
            sel = np.arange(self.num_envs)
        else:
            mask = np.asarray(only)
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(
                    f"reset's 'only' must be a boolean mask of shape ({self.num_envs},) (one "
                    f"entry per formation), got dtype {mask.dtype} and shape {mask.shape}"
                )
            sel = np.flatnonzero(mask)
        if seeds is None:
            seeds = [int(self._rngs[b].integers(0, self.episode_seed_high)) for b in sel]
        if isinstance(seeds, (str, bytes)) or not hasattr(seeds, "__len__"):
            raise ValueError(f"reset needs a sequence of {sel.size} seeds, got {seeds!r}")
        # checked before any state is touched: a refused reset leaves the formations' seed
        # streams and scenarios as they were
        if len(seeds) != sel.size or not all(is_seed(s) for s in seeds):
            raise ValueError(
                f"reset needs {sel.size} integer seeds >= 0 and < 2**62 (one per restarted "
                f"formation), got {list(seeds)!r}"
            )
        seeds = [int(s) for s in seeds]
        for b, s in zip(sel, seeds, strict=True):
            self._rngs[b] = np.random.default_rng(np.random.SeedSequence([s, 99]))
            if self.spec is not None:
                sc = draw_scenario(self.base, self.spec, np.random.default_rng([s, 1]))
                self.sim.set_scenario(int(b), sc)
        self.sim.reset(seeds=seeds, only=sel)
        self.u_max[sel] = self.sim.act[sel, :, :3]
        self.steps[sel] = 0
        self._last_action[sel] = 0.0
        now = self._observe_now()
        self._push_slots(now, sel)
        return self._with_oracle(self._with_history(now))

    def observe(self) -> np.ndarray:
        """Observations ``(B, N, obs_dim)`` float32 (module docstring)."""
        return self._with_oracle(self._with_history(self._observe_now()))

    def _observe_now(self) -> np.ndarray:
        """The v1 observation ``(B, N, obs_base)`` float32 now (:func:`_observe`)."""
        s = self.sim
        obs = np.empty((self.num_envs, self.n_auv, self.obs_base), dtype=np.float32)
        _observe(
            s.x, s.o_seen, s.o_fun, s.o_w1, s.u_ref, s.o_age, s.act, s.o_rel, s.auv_ptr,
            s.auv_edges, s.edge_send, s.edge_link, self.controller.g0_large, self.n_slots, obs,
        )  # fmt: skip
        return obs

    def _with_history(self, obs: np.ndarray) -> np.ndarray:
        """``obs (B, N, obs_base)`` followed by the slot history's blocks (``slot_history``
        of them, the ring's entries ``j * stride`` periods before now)."""
        if not self.slot_history:
            return obs
        n = self._ring.shape[0]
        past = [
            self._ring[(self._ring_at - j * self.slot_history_stride) % n]
            for j in range(1, self.slot_history + 1)
        ]
        return np.concatenate([obs, *past], axis=2)

    def _with_oracle(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` followed by the slots' oracle blocks when ``oracle_slots``: per slot, the
        true minus the estimated virtual point of its neighbour (position over 10 m, velocity
        over 2 m/s, as the slot's relative state; clipped to ``OBS_BOUND``), from the per-link
        estimates ``o_est`` and the true states of the same instant."""
        if not self.oracle_slots:
            return obs
        s = self.sim
        n_b, n = self.num_envs, self.n_auv
        block = np.zeros((n_b, n, self.n_slots, SLOT_ORACLE))
        counts = np.diff(s.auv_ptr)
        owner = np.repeat(np.arange(n), counts)  # the receiving AUV of each of its entries
        slot = np.arange(owner.size) - s.auv_ptr[owner]
        edge = s.auv_edges[: owner.size]
        send = s.edge_send[edge]
        keep = (send >= 0) & (slot < self.n_slots)  # the leader's slots stay zero: it is exact
        if keep.any():
            j, lk = send[keep], s.edge_link[edge[keep]]
            ell = s.prm[:, j, P_ELL]  # (B, E') the sender's point distance [m]
            true, est = s.x[:, j], s.o_est[:, lk]
            err = np.concatenate(
                [
                    (point(true[..., :5], ell) - point(est[..., :5], ell)) / 10.0,
                    (point_rate(true, ell) - point_rate(est, ell)) / 2.0,
                ],
                axis=-1,
            )
            block[:, owner[keep], slot[keep]] = err
        np.clip(block, -OBS_BOUND, OBS_BOUND, out=block)
        return np.concatenate([obs, block.reshape(n_b, n, -1).astype(np.float32)], axis=2)

    def _push_slots(self, obs: np.ndarray, sel: np.ndarray | None = None) -> None:
        """Record the slot blocks of ``obs (B, N, obs_base)`` as now: after a step, for every
        formation (the ring moves on one period); after a reset, for ``sel`` only, whose past
        is cleared first (zeros: before the episode's start)."""
        if not self.slot_history:
            return
        if sel is None:
            self._ring_at = (self._ring_at + 1) % self._ring.shape[0]
            self._ring[self._ring_at] = obs[:, :, OWN : self.obs_base]
        else:
            self._ring[:, sel] = 0.0
            self._ring[self._ring_at, sel] = obs[sel, :, OWN : self.obs_base]

    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action)
        if a.shape != (self.num_envs, self.n_auv, 3):
            raise ValueError(
                f"action must have shape ({self.num_envs}, {self.n_auv}, 3), got {a.shape}"
            )
        if a.dtype.kind not in "fiu":
            raise ValueError(f"action must be numeric, got dtype {a.dtype}")
        if a.dtype not in (np.float32, np.float64) or not a.dtype.isnative:
            a = a.astype(np.float64)  # float16, integers, non-native byte order
        return a

    def _apply(self, action, u_ext: np.ndarray, sat0: np.ndarray) -> None:
        a = self._check_action(action)
        mode = ACTION_MODES[self.action_mode]
        if not _apply_action(
            a, mode, self.residual_authority, self.u_max, self._last_action, u_ext,
            self.sim.acc, sat0,
        ):  # fmt: skip
            raise NonFiniteAction("action contains NaN or inf; it is not applied")

    def scale_action(self, action: np.ndarray) -> np.ndarray:
        """Validated, clipped action ``(B, N, 3)`` in ``[-1, 1]`` -> force/moment [N, N m]
        (zero in ``"reference"`` mode)."""
        force = np.empty((self.num_envs, self.n_auv, 3))
        self._apply(action, force, np.empty((self.num_envs, self.n_auv)))
        return force

    def step(self, action: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """Advance every formation one control period with ``action (B, N, 3)``; with the
        boolean mask ``active (B,)`` only those formations move (the others' rows of the result
        describe their unchanged state; the batched TorchRL env's variable N uses it)."""
        s = self.sim
        nb_, n = self.num_envs, self.n_auv
        sat0 = np.empty((nb_, n))
        # the action goes straight into the simulation's input (validated first)
        self._apply(action, s.u_ext, sat0)
        s.advance_with_u_ext(self.n_sub, active=active)
        return self._finish(sat0)

    def step_forces(self, forces: np.ndarray) -> StepResult:
        """Advance every formation one control period with the commanded forces and moments
        ``forces (B, N, 3)`` [N, N m, N m] written as they are into the simulation's input: the
        path of a Python controller (:mod:`~auv_formation_env.controller_api`), whose commands
        the actuator model saturates like the built-ins' (never rescaled here). Needs
        ``action_mode="direct"``; the reward's effort term sees ``forces / u_max`` clipped to
        ``[-1, 1]``, as it sees a direct action."""
        if self.action_mode != "direct":
            raise ValueError(f"step_forces needs action_mode='direct', not {self.action_mode!r}")
        f = np.asarray(forces, dtype=np.float64)
        if f.shape != (self.num_envs, self.n_auv, 3):
            raise ValueError(
                f"forces must have shape ({self.num_envs}, {self.n_auv}, 3), got {f.shape}"
            )
        if not np.isfinite(f).all():
            raise NonFiniteAction("forces contain NaN or inf; they are not applied")
        s = self.sim
        sat0 = s.acc[..., A_SAT : A_SAT + 3].sum(axis=2)
        np.clip(f / self.u_max, -1.0, 1.0, out=self._last_action)
        s.u_ext[...] = f
        s.advance_with_u_ext(self.n_sub)
        return self._finish(sat0)

    def _finish(self, sat0: np.ndarray) -> StepResult:
        """Observation, rewards, statistics and info after a control period (``sat0 (B, N)``
        the saturation counters before it)."""
        s = self.sim
        rc = self.reward_config
        if self._held is None:
            self._held = hold(self._held_arrays())
        obs, reward, cost, pred, sat, n_faults, terminated, truncated, diverged, te, fu, fl = (
            _finish_step(
                self._held, sat0, self.controller.g0_large, self.n_slots, rc.w_error,
                rc.w_effort, rc.exit_penalty, rc.w_abs, self.n_sub, s.dt, self.max_steps,
                self.terminate_on_exit, self.obs_base,
            )
        )  # fmt: skip
        self._push_slots(obs)
        obs = self._with_oracle(self._with_history(obs))
        if rc.team != 0.0:  # (a zero share leaves the per-AUV reward's bits untouched)
            reward = (
                (1.0 - rc.team) * reward + rc.team * reward.mean(axis=1, keepdims=True)
            ).astype(reward.dtype)
        info = self._info(te, fu, fl, cost, sat, pred, diverged, n_faults)
        return StepResult(obs, reward, terminated, truncated, info)

    def _held_arrays(self) -> tuple:
        """The arrays :func:`_finish_step` reads, in its order (all changed in place only)."""
        s = self.sim
        return (
            s.x, s.o_seen, s.o_fun, s.o_w1, s.u_ref, s.o_age, s.act, s.o_rel, s.auv_ptr,
            s.auv_edges, s.edge_send, s.edge_link, s.o_err, s.status, self._last_action, s.o_est,
            s.link_send, s.link_recv, s.acc, s.faults, s.step_index, self.steps,
        )  # fmt: skip

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_held"] = None  # compiled, of this process: remade on the next step
        return state

    def _info(self, te, fu, fl, cost, sat, pred, diverged, n_faults) -> dict[str, np.ndarray]:
        """The info dict (keys :data:`INFO_KEYS`) of the given arrays (the true error and the
        funnel's sides as copies, not views of the state) and the current time."""
        return {
            "true_error": te,
            "funnel_upper": fu,
            "funnel_lower": fl,
            "cost": cost,
            "saturation": sat,
            "prediction_error": pred,
            "time": self.sim.times,
            "diverged": diverged,
            "faults_active": n_faults,
        }

    def reset_info(self) -> dict[str, np.ndarray]:
        """The info of the current state as a reset reports it: the keys, shapes and dtypes of
        :meth:`step`'s info (:data:`INFO_KEYS`), with the quantities of the state now (true
        error, funnel, prediction error, time, diverged, faults active) and zero for those of a
        control period (``cost``, ``saturation``: no period has run since the reset).

        Returns:
            ``true_error``, ``funnel_upper``, ``funnel_lower`` ``(B, N, 3)`` [m];
            ``cost``, ``saturation``, ``prediction_error`` [m] ``(B, N)`` float64;
            ``time`` [s] ``(B,)`` float64, ``diverged`` ``(B,)`` bool, ``faults_active``
            ``(B,)`` int64.
        """
        s = self.sim
        nb_, n = self.num_envs, self.n_auv
        rc = self.reward_config
        pred = np.empty((nb_, n))
        _rewards(
            s.o_err, s.o_fun, s.status, np.zeros((nb_, n, 3)), s.x, s.o_est, s.link_send,
            s.link_recv, rc.w_error, rc.w_effort, rc.exit_penalty, rc.w_abs, np.empty((nb_, n)),
            np.empty((nb_, n), dtype=np.bool_), pred,
        )  # fmt: skip
        zero = np.zeros((nb_, n))
        te, fu, fl = s.o_err.copy(), s.o_fun[..., UP].copy(), s.o_fun[..., LO].copy()
        return self._info(te, fu, fl, zero, zero.copy(), pred, s.status >= 0, self.faults_active())

    def faults_active(self) -> np.ndarray:
        """Number of faults active now in each formation ``(B,)`` (see :mod:`faults`)."""
        s = self.sim
        out = np.empty(self.num_envs, dtype=np.int64)
        _active_faults(s.faults, s.step_index, s.dt, out)
        return out

    def state(self, n_max: int | None = None) -> np.ndarray:
        """Global true state ``(B, 1 + STATE_PER_AUV * n_max)`` float32 for centralised
        critics (``n_max`` AUV blocks, default N; blocks above N are zero): the same index
        holds the same quantity of the same AUV for any N.

        | index | quantity |
        |---|---|
        | 0 | time / horizon |
        | 1 + 20k | 1 if AUV k+1 is present, else 0 (all of AUV k+1's block is 0) |
        | 2 + 20k ... 4 + 20k | true position relative to the leader's / 100 m |
        | 5 + 20k ... 11 + 20k | pitch, yaw [rad], velocities u, v, w [m/s], rates q, r [rad/s] |
        | 12 + 20k ... 14 + 20k | true error (19) over the funnel half-width on its side |
        | 15 + 20k ... 20 + 20k | funnel half-widths (x upper, x lower, y ..., z ...) / g0_large |

        Every entry is clipped to ``[-10, 10]``."""
        s = self.sim
        n_max = self.n_auv if n_max is None else int(n_max)
        if n_max < self.n_auv:
            raise ValueError(f"n_max must be >= the formation's N = {self.n_auv}, got {n_max}")
        lead = np.empty((self.num_envs, 3))
        _leader_points(
            s.lead_tab, s.off_tab, s.dist_tab, s.leadsig, s.osig, s.step_index, s.dt, lead
        )
        blocks = np.zeros((self.num_envs, n_max, STATE_PER_AUV))
        n = self.n_auv
        blocks[:, :n, SB_PRESENT] = 1.0
        x = blocks[:, :n, SB_X : SB_X + N_STATE]
        x[...] = s.x
        x[..., IX_X : IX_Z + 1] = (x[..., IX_X : IX_Z + 1] - lead[:, None, :]) / 100.0
        e = s.o_err
        rho = np.where(e >= 0.0, s.o_fun[..., UP], s.o_fun[..., LO])
        blocks[:, :n, SB_ERR : SB_ERR + 3] = e / rho
        fun = s.o_fun.reshape(self.num_envs, n, 6) / self.controller.g0_large
        blocks[:, :n, SB_FUN : SB_FUN + 6] = fun
        out = np.empty((self.num_envs, ST_AUV + n_max * STATE_PER_AUV))
        out[:, ST_TIME] = s.times / self.horizon
        out[:, ST_AUV:] = blocks.reshape(self.num_envs, -1)
        return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)

    @property
    def state_dim(self) -> int:
        """Length of :meth:`state` (``1 + STATE_PER_AUV * N``)."""
        return ST_AUV + self.n_auv * STATE_PER_AUV


def render_data(core: FormationCore, b: int = 0):
    """``(t, virtual points (N, 3), leader point (3,), true error / funnel (N, 3))`` of one
    formation, for :class:`~auv_formation_env.render.Renderer`."""
    from .virtual_point import point

    s = core.sim
    ell = s.prm[b, :, P_ELL]
    pts = point(s.x[b, :, :5], ell)
    t = float(s.times[b])
    lead = s.scenarios[b].leader(t)[0]
    e = s.o_err[b]
    rho = np.where(e >= 0.0, s.o_fun[b, ..., UP], s.o_fun[b, ..., LO])
    return t, pts, lead, e / rho


class LazyRendering:
    """Rendering shared by the env adapters: nothing is drawn (nor matplotlib imported) until
    the first :meth:`render`; from then on every reset and step extends the trail. The
    process's matplotlib backend is never changed (see :mod:`auv_formation_env.render`);
    copies and pickles drop the renderer (the copy's trail starts at its next render).

    Args:
        mode: ``None``, ``"rgb_array"`` or ``"human"``.
    """

    MODES = (None, "rgb_array", "human")

    def __init__(self, mode: str | None) -> None:
        if mode not in self.MODES:
            raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', got {mode!r}")
        self.mode = mode
        self.renderer = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "renderer": None}

    def reset(self, core: FormationCore) -> None:
        """A new episode: restart the trail (new panels if the formation was resampled)."""
        if self.renderer is not None:
            self.renderer.clear(core.n_auv, core.sim.scenarios[0].graph.edges)
            self.renderer.push(*render_data(core))

    def step(self, core: FormationCore) -> None:
        """Extend the trail after a step."""
        if self.renderer is not None:
            self.renderer.push(*render_data(core))

    def render(self, core: FormationCore):
        """The frame ``(H, W, 3)`` uint8 (``rgb_array``), or show it (``human``: ``None``)."""
        if self.mode is None:
            return None
        if self.renderer is None:
            from .render import Renderer

            edges = core.sim.scenarios[0].graph.edges
            self.renderer = Renderer(core.n_auv, edges=edges, mode=self.mode)
            self.renderer.push(*render_data(core))
        if self.mode == "human":
            self.renderer.show()  # a live window; without one it warned once, draws nothing
            return None
        return self.renderer.frame()

    def close(self) -> None:
        """Release the figure (close the window)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
