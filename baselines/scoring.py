"""Score any policy through the same env and the same metrics as the closed-loop runner.

:func:`evaluate` runs the episodes of a policy in one batched core (one formation each), seeded
``seed, seed + 1, ...``, and scores them with :mod:`auv_formation_env.runner`'s metrics. A
policy is a reference controller's name (:data:`baselines.config.CONTROLLERS`: ``reference``
is PPC + RSIOP with zero residual, ``backstepping`` is backstepping + delayed samples, the
paper's comparison, ...), a path to an SB3 ``.zip`` (PPO or SAC), or an RLlib checkpoint
directory of :mod:`baselines.rllib_ppo`; a learned policy acts as the residual of the reference
it was trained on (:data:`baselines.config.REFERENCES`). The command line is
:mod:`baselines.evaluate`; :func:`baselines.ray_backend.evaluator` picks the backend.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.controller_api import (
    ControllerDriver,
    controller_label,
    controller_period,
    is_controller_spec,
    load_controller,
    missing_methods,
)
from auv_formation_env.env_core import FormationCore, RandomizeSpec, resolve_scenario
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.runner import held_metrics, summarize

from .config import CONTROLLERS, REFERENCES, TrainConfig, controller_config
from .policy_io import (
    check_policy_spaces,
    env_settings,
    is_recurrent,
    load_policy,
    policy_env_settings,
    policy_sizes,
)
from .stats import summarize_episodes

__all__ = ["evaluate", "is_python_controller", "policy_threads"]


@contextmanager
def policy_threads(model: Any) -> Iterator[None]:
    """Run the body with torch on one thread when ``model`` is a learned policy, restoring
    torch's thread count afterwards. The policies are small MLPs evaluated on one batch per
    control step: torch's parallel regions cost more than they give there, and when the other
    core is busy they wait for a descheduled thread (measured on the ``n8`` tier, 50 episodes of
    30 s beside a loaded machine: 34 s of torch time on 2 threads, 0.2 s on one)."""
    if model is None:
        yield
        return
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def is_python_controller(policy: Any) -> bool:
    """Whether ``policy`` names (``package.module:Class``, not an existing file) or is a Python
    controller (:mod:`auv_formation_env.controller_api`)."""
    if isinstance(policy, str):
        spec = policy not in CONTROLLERS and is_controller_spec(policy)
        return spec and not Path(policy).exists()
    return not missing_methods(policy)


def evaluate(
    policy: Any,
    scenario: Any = "paper",
    episodes: int = 10,
    seed: int = 0,
    horizon: float | None = None,
    randomize: RandomizeSpec | None = None,
    record: bool = True,
    residual_authority: float | None = None,
    control_period: float | None = None,
    allow_pickle: bool = False,
    accept_default_settings: bool = False,
    controller_args: str | Path | dict | None = None,
    oracle_view: bool = False,
    extrapolate: bool = False,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy`` and return per-episode metrics and a summary.

    ``policy`` may also be a Python controller (:mod:`auv_formation_env.controller_api`), as an
    object or as ``"package.module:Class"`` (imported, with ``controller_args`` for its
    constructor: importing runs its code); it commands the forces from the on-board views at
    its own ``period`` (``control_period`` must then be None) with the built-in estimator
    (RSIOP) behind the views, ``oracle_view`` adding the true neighbour states, and is scored
    on Table 4's funnel like the built-ins.

    A learned policy acts with the residual authority and control period it was trained with
    (:func:`baselines.policy_io.policy_env_settings`; a policy without its ``config.json`` is
    refused unless ``accept_default_settings``) unless ``residual_authority`` /
    ``control_period`` [s] are given; a reference controller runs at ``control_period``
    (default 0.1 s), where it matters only for the recorded traces and the per-period return.
    Policy files are loaded without unpickling unless ``allow_pickle``
    (:func:`baselines.policy_io.load_policy`).

    **Outside its training sizes a learned policy's residual is off** unless ``extrapolate``:
    on a formation of N AUVs that its training never had
    (:func:`baselines.policy_io.policy_sizes`), the reference controller acts alone (a zero
    residual), and ``"residual_off"`` says why. A residual trained on four AUVs does harm on
    the layered graph of sixteen (docs/baselines.md, "No harm done"); ``extrapolate=True``
    applies it anyway.

    A diverged formation is frozen, so its IAE stops growing there. Each episode therefore
    also has ``iae_held``: the IAE to the horizon with the last finite true error of each AUV
    held from the divergence on (equal to ``iae`` when nothing diverged), so that diverging
    early does not score better than staying in formation badly; likewise
    ``funnel_exit_steps_held`` adds the remaining AUV-steps in which that held error is outside
    the still-shrinking funnel (:func:`auv_formation_env.runner.held_exit_steps`).

    Returns:
        ``{"policy", "episodes": [metrics + iae_held + mean_return + cost + diverged],
        "summary": {key: {"mean", "ci95"}}, "traces": (T, K, N, 3) true errors,
        "funnel": (T, K, N, 3, 2)}``.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    model = None
    slots = None
    user = None
    settings = env_settings(TrainConfig())  # the training defaults
    if (controller_args is not None or oracle_view) and not is_python_controller(policy):
        raise ValueError("controller_args and oracle_view are for Python controllers")
    if is_python_controller(policy):
        user = (
            load_controller(policy, controller_args, search_cwd=True)
            if isinstance(policy, str)
            else policy
        )
        if control_period is not None or residual_authority is not None:
            raise ValueError(
                f"{controller_label(user)} is a Python controller: it acts at its own period "
                "and commands the forces (no control_period or residual_authority)"
            )
        scenario = resolve_scenario(scenario)  # once: its dt sets the period, the core takes it
        control_period = controller_period(user, scenario.dt)[1]
        ck, ek, mode = "none", "rsiop", "direct"
    elif policy in CONTROLLERS:
        ck, ek = CONTROLLERS[policy].controller, CONTROLLERS[policy].estimator
        mode = "reference"
    else:
        explicit = residual_authority is not None and control_period is not None
        settings = policy_env_settings(policy, accept_defaults=accept_default_settings or explicit)
        model = load_policy(policy, allow_pickle=allow_pickle)
        ck = REFERENCES[settings["reference"]]
        ek = "rsiop"
        mode = "residual"
        # the policy's observation fixes the number of neighbour slots (24 + 8 K entries)
        slots = check_policy_spaces(
            model, str(policy), settings["slot_history"], settings["oracle_slots"]
        )
        if hasattr(model, "n_auv"):
            model.n_auv = None  # set below, once the formation size is known
    core = FormationCore(
        scenario=scenario,
        num_envs=episodes,
        action_mode=mode,
        controller=controller_config(ck),
        estimator=EstimatorConfig(kind=ek),
        randomize=randomize,
        horizon=horizon,
        residual_authority=(
            settings["residual_authority"] if residual_authority is None else residual_authority
        ),
        control_period=settings["control_period"] if control_period is None else control_period,
        max_neighbours=slots,
        slot_history=settings["slot_history"],
        slot_history_stride=settings["slot_history_stride"],
        oracle_slots=settings["oracle_slots"],
    )
    b, n = core.num_envs, core.n_auv
    residual_off = None  # why a learned policy's residual is not applied
    if model is not None and not extrapolate:
        sizes = policy_sizes(policy)
        if sizes is not None and n not in sizes:
            residual_off = (
                f"N = {n} is outside the formation sizes {policy} was trained on "
                f"({', '.join(map(str, sizes))}): its residual is off (zero: the reference "
                "acts alone); extrapolate=True (--extrapolate) applies it anyway"
            )
            model = None
    if record:  # traces (3) and funnel (6) floats per AUV, formation and control step
        from auv_formation_env.runner import MEMORY_FRACTION, MemoryBudgetError, available_memory

        need, avail = 8 * 9 * b * n * core.max_steps, available_memory()
        if avail is not None and need > MEMORY_FRACTION * avail:
            raise MemoryBudgetError(
                f"the traces of {b} episode(s) of {core.max_steps} control steps of {n} AUVs "
                f"would need {need / 2**30:,.1f} GiB but {avail / 2**30:,.1f} GiB is available "
                f"(traces may use {MEMORY_FRACTION:.0%}); evaluate without them (record=False, "
                "--no-plots), with fewer episodes or a shorter horizon"
            )
    obs = core.reset(seeds=[seed + k for k in range(episodes)])
    if model is not None and hasattr(model, "n_auv"):
        model.n_auv = n
    driver = None
    if user is not None:
        driver = ControllerDriver(user, core.sim, oracle=oracle_view)
        driver.reset()
    # a recurrent policy (RecurrentPPO): every episode starts together from a zero hidden
    # state, and no episode restarts before the horizon (a diverged one runs on, unscored)
    recurrent = model is not None and is_recurrent(model)
    hidden, starts = None, np.ones(b * n, dtype=bool)
    returns = np.zeros(b)
    cost = np.zeros(b)
    alive = np.ones(b, dtype=bool)
    last_err = np.zeros((b, n, 3))  # last finite true error of each formation [m]
    zero = np.zeros((b, n, 3))
    traces, funnel = [], []
    with policy_threads(model):
        for _ in range(core.max_steps):
            if driver is not None:
                r = core.step_forces(driver.act())
            else:
                if model is None:
                    act = zero
                else:
                    if recurrent:  # one hidden state per AUV slot, zero at the episodes' start
                        act, hidden = model.predict(
                            obs.reshape(b * n, -1), state=hidden, episode_start=starts,
                            deterministic=True,
                        )  # fmt: skip
                        starts = np.zeros(b * n, dtype=bool)
                    else:
                        act, _ = model.predict(obs.reshape(b * n, -1), deterministic=True)
                    act = np.asarray(act, dtype=np.float64).reshape(b, n, 3)
                r = core.step(act)
            obs = r.obs
            returns += np.where(alive, r.reward.mean(axis=1), 0.0)
            cost += np.where(alive, r.info["cost"].sum(axis=1), 0.0)
            err = r.info["true_error"]
            fin = alive & np.isfinite(err).all(axis=(1, 2))
            last_err[fin] = err[fin]
            alive &= ~r.terminated
            if record:
                traces.append(err.copy())
                funnel.append(np.stack([r.info["funnel_upper"], r.info["funnel_lower"]], axis=-1))
    rows = []
    horizon_s = core.max_steps * core.control_period
    for k in range(b):
        m = summarize(core.sim, k)
        if m.get("nonfinite_metrics"):
            raise ValueError(
                f"episode {k} (seed {seed + k}) has non-finite metrics "
                f"({', '.join(m['nonfinite_metrics'])}) from finite inputs: the scenario's "
                "values overflow them (a huge offset or leader term?); evaluate scores episodes "
                "whose metrics are finite"
            )
        m["mean_return"] = float(returns[k])
        m["cost"] = float(cost[k])
        m["diverged"] = bool(core.sim.status[k] >= 0)
        m.update(held_metrics(core.sim, k, m, last_err[k], horizon_s))
        m["seed"] = seed + k
        rows.append(m)
    out = {
        "policy": str(policy) if driver is None else driver.label,
        "controller": ck if driver is None else driver.describe(),
        "estimator": ek,
        "residual_authority": core.residual_authority,
        "control_period": core.control_period,
        "residual_off": residual_off,
        "episodes": rows,
        "summary": summarize_episodes(rows),
    }
    if record:
        out["traces"] = np.stack(traces)
        out["funnel"] = np.stack(funnel)
        out["dt"] = core.control_period
    return out
