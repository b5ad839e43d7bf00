"""The backends of ``evaluate`` and ``benchmark`` (:func:`evaluator`): local, all episodes in
one batched core (:func:`baselines.scoring.evaluate`), or Ray, one Ray task per episode
(:func:`evaluate_ray`; optional extra ``distributed``: ``pip install -e '.[distributed]'``).

A formation's result does not depend on which batch it runs in (the core is bit-for-bit the same
alone or batched), so one episode per task gives exactly the local backend's numbers for the
same seeds (for reference controllers exactly; a neural policy's batched forward pass may round
differently from a one-episode batch, so its numbers can differ in the last bits). ``address``
connects to a running cluster (``ray start --head`` ...); without it Ray
starts locally.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from auv_formation_env.env_core import RandomizeSpec

from . import scoring
from .stats import summarize_episodes

__all__ = ["evaluator", "evaluate_ray", "init"]


def evaluator(backend: str = "local", address: str | None = None) -> Callable[..., dict[str, Any]]:
    """The evaluation of a backend, called as :func:`baselines.scoring.evaluate` is (``policy,
    scenario, episodes, seed``, then ``horizon``, ``randomize``, ``record``, ``allow_pickle``,
    ``accept_default_settings``, ``extrapolate`` by name): ``"ray"``: :func:`evaluate_ray` on the
    cluster at ``address`` (None: Ray started locally); any other backend:
    :func:`baselines.scoring.evaluate` (one batched core)."""
    if backend == "ray":
        return functools.partial(evaluate_ray, address=address)
    return scoring.evaluate


def _ray():
    """The ``ray`` module; ``ValueError`` saying which extra brings it when it is missing."""
    try:
        import ray
    except ImportError as exc:
        raise ValueError(
            f"--backend ray needs the distributed extra ({exc.name or 'ray'} is missing): "
            "pip install -e '.[distributed]', or use --backend local"
        ) from None
    return ray


def init(address: str | None = None, num_cpus: int | None = None) -> None:
    """Start or join Ray once per process."""
    ray = _ray()

    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)


def _chunk(policy, scenario, seed, count, horizon, randomize, record, trust):
    return scoring.evaluate(
        policy, scenario, episodes=count, seed=seed, horizon=horizon, randomize=randomize,
        record=record, **trust,
    )  # fmt: skip


def evaluate_ray(
    policy: str,
    scenario: Any = "paper",
    episodes: int = 10,
    seed: int = 0,
    horizon: float | None = None,
    randomize: RandomizeSpec | None = None,
    record: bool = True,
    address: str | None = None,
    episodes_per_task: int = 1,
    allow_pickle: bool = False,
    accept_default_settings: bool = False,
    extrapolate: bool = False,
) -> dict[str, Any]:
    """:func:`baselines.scoring.evaluate` with one Ray task per episode (same result, with the
    same settings recorded), or per chunk of ``episodes_per_task`` episodes, batched in one
    core (less per-task overhead)."""
    import numpy as np

    ray = _ray()
    trust = {
        "allow_pickle": allow_pickle,
        "accept_default_settings": accept_default_settings,
        "extrapolate": extrapolate,
    }
    init(address)
    task = ray.remote(_chunk)
    starts = list(range(0, episodes, max(1, int(episodes_per_task))))
    futures = [
        task.remote(policy, scenario, seed + a, min(episodes_per_task, episodes - a), horizon,
                    randomize, record, trust)
        for a in starts
    ]  # fmt: skip
    parts = ray.get(futures)
    rows = [row for p in parts for row in p["episodes"]]
    keys = (
        "policy", "controller", "estimator", "residual_authority", "control_period", "residual_off"
    )  # fmt: skip
    out = {k: parts[0][k] for k in keys}
    out["episodes"] = rows
    out["summary"] = summarize_episodes(rows)
    if record:
        out["traces"] = np.concatenate([p["traces"] for p in parts], axis=1)
        out["funnel"] = np.concatenate([p["funnel"] for p in parts], axis=1)
        out["dt"] = parts[0]["dt"]
    return out
