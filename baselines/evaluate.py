"""Score any policy through the same env and the same metrics as the closed-loop runner.

    python -m baselines.evaluate --policy reference --scenario paper --episodes 10 --seed 0 \\
        --out runs/eval

Policies: ``reference`` (PPC + RSIOP, zero residual), ``ppc-delayed``, ``ppc-oracle``,
``backstepping`` (backstepping + delayed samples, the paper's comparison), a path to an SB3
``.zip`` (PPO or SAC), or an RLlib checkpoint directory of :mod:`baselines.rllib_ppo`; learned
policies act as the residual of PPC + RSIOP. All episodes of a call run in one
batched core (one formation each), seeded ``seed, seed + 1, ...``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env import atomic
from auv_formation_env.cli import nonnegative_int
from auv_formation_env.env_core import OWN, SLOT, FormationCore, RandomizeSpec, obs_slots
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.runner import held_exit_steps, held_metrics, summarize

from .config import CONTROLLERS, REFERENCES, TrainConfig, controller_config
from .stats import flat_metrics, summarize_episodes

__all__ = [
    "evaluate",
    "held_exit_steps",
    "load_policy",
    "policy_env_settings",
    "main",
]


def load_policy(path: str | Path, allow_pickle: bool = False):
    """An SB3 model from a ``.zip`` (PPO or SAC) on the CPU, loaded without unpickling anything
    (:func:`baselines.policy_io.load_sb3`), or an RLlib checkpoint directory of
    :mod:`baselines.rllib_ppo`, which is a pickle and loads only with ``allow_pickle``.

    Raises:
        FileNotFoundError: no such file.
        baselines.policy_io.UnsafePolicyError: loading would unpickle (and not
            ``allow_pickle``).
        ValueError: not a policy.
    """
    from .policy_io import UnsafePolicyError, load_sb3

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no policy file {str(path)!r}")
    if path.is_dir():
        if not (path / "AUV_FORMATION_RLLIB").exists():
            raise ValueError(f"{str(path)!r} is a directory, not a policy .zip or RLlib checkpoint")
        if not allow_pickle:
            raise UnsafePolicyError(
                f"{str(path)!r} is an RLlib checkpoint, which is a pickle: loading it can run "
                "code; pass --allow-pickle (allow_pickle=True) only if you trust it"
            )
        from .rllib_ppo import RLlibPolicy  # an RLlib checkpoint (baselines.rllib_ppo)

        return RLlibPolicy(path)
    try:
        return load_sb3(path, allow_pickle=allow_pickle)
    except (UnsafePolicyError, FileNotFoundError):
        raise
    except Exception as exc:  # noqa: BLE001 - SB3 raises many kinds on a file that is not one
        raise ValueError(f"cannot load {str(path)!r} as an SB3 PPO or SAC model: {exc}") from exc


class MissingPolicyConfigError(ValueError):
    """A learned policy without the training ``config.json`` that fixes its settings."""


def check_policy_spaces(model: Any, policy: str) -> int:
    """The number of neighbour slots ``K`` of a policy's observation (``OWN + SLOT K``
    numbers, :func:`~auv_formation_env.env_core.obs_slots`);
    ``ValueError`` naming both shapes if the policy was not trained on this environment."""
    obs = tuple(getattr(getattr(model, "observation_space", None), "shape", None) or ())
    act = tuple(getattr(getattr(model, "action_space", None), "shape", None) or ())
    slots = obs_slots(obs[0]) if len(obs) == 1 else None
    if slots is None or act != (3,):
        raise ValueError(
            f"policy {policy!r} was not trained on this environment: it observes shape {obs} "
            f"and acts with shape {act}; the environment observes ({OWN} + {SLOT} K,) with K >= 1 "
            "neighbour slots and acts with (3,)"
        )
    return slots


def policy_config_path(path: str | Path) -> Path | None:
    """The training ``config.json`` of a learned policy: beside it (``out/model.zip``), one
    level up (``out/checkpoints/*.zip``), or inside an RLlib checkpoint directory; None if
    there is none."""
    path = Path(path)
    if path.is_dir():
        cands: tuple[Path, ...] = (path / "config.json",)
    else:
        cands = (path.parent / "config.json", path.parent.parent / "config.json")
    return next((c for c in cands if c.is_file()), None)


def policy_env_settings(path: str | Path, accept_defaults: bool = False) -> dict[str, float]:
    """The env settings a learned policy acts under: ``residual_authority`` (a fraction of each
    channel's limit) and ``control_period`` [s], read from the ``config.json`` that training saved
    beside it (:func:`policy_config_path`).

    Raises:
        MissingPolicyConfigError: there is none (a policy copied without it would silently act
            at the defaults), unless ``accept_defaults``: then the training defaults
            (:class:`~baselines.config.TrainConfig`).
    """
    cfg = TrainConfig()
    cand = policy_config_path(path)
    if cand is None and not accept_defaults:
        raise MissingPolicyConfigError(
            f"policy {str(path)!r} has no training config.json beside it (or one level up), so "
            "its residual authority and control period are unknown; copy its run's config.json "
            "beside it, or pass --accept-default-settings to act at the defaults "
            f"(residual_authority {cfg.residual_authority}, control_period "
            f"{cfg.control_period} s)"
        )
    if cand is not None:
        try:
            cfg = TrainConfig.load(cand)
        except (OSError, ValueError, TypeError) as exc:
            raise ValueError(f"cannot read the policy's training config {cand}: {exc}") from exc
        _check_same_run(Path(path), cfg, cand)
    return _env_settings(cfg)


def _check_same_run(path: Path, cfg: TrainConfig, cand: Path) -> None:
    """``ValueError`` when the model ``path`` and the ``config.json`` found for it (``cand``)
    carry different run ids: a model copied into another run's folder would act with that
    run's settings. Models and configs without a run id (older versions) are not compared."""
    if not path.is_file() or cfg.run_id is None:
        return
    from .rundir import checkpoint_info

    try:
        model_run = checkpoint_info(path)["run_id"]
    except ValueError:
        return  # unreadable: the loader says so
    if model_run is not None and model_run != cfg.run_id:
        raise ValueError(
            f"policy {str(path)!r} is a model of run {model_run}, but the config.json found for "
            f"it ({str(cand)!r}) is run {cfg.run_id}'s: its settings are not the policy's; put the "
            "policy's own config.json beside it"
        )


def _env_settings(cfg: Any) -> dict[str, Any]:
    return {
        "residual_authority": cfg.residual_authority,
        "control_period": cfg.control_period,
        "reference": cfg.reference,
    }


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


def evaluate(
    policy: str,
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
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy`` and return per-episode metrics and a summary.

    A learned policy acts with the residual authority and control period it was trained with
    (:func:`policy_env_settings`; a policy without its ``config.json`` is refused unless
    ``accept_default_settings``) unless ``residual_authority`` / ``control_period`` [s] are
    given; a reference controller runs at ``control_period`` (default 0.1 s), where it matters
    only for the recorded traces and the per-period return. Policy files are loaded without
    unpickling unless ``allow_pickle`` (:func:`load_policy`).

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
    settings = _env_settings(TrainConfig())  # the training defaults
    if policy in CONTROLLERS:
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
        slots = check_policy_spaces(model, str(policy))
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
    )
    b, n = core.num_envs, core.n_auv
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
    returns = np.zeros(b)
    cost = np.zeros(b)
    alive = np.ones(b, dtype=bool)
    last_err = np.zeros((b, n, 3))  # last finite true error of each formation [m]
    zero = np.zeros((b, n, 3))
    traces, funnel = [], []
    with policy_threads(model):
        for _ in range(core.max_steps):
            if model is None:
                act = zero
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
        "policy": str(policy),
        "controller": ck,
        "estimator": ek,
        "residual_authority": core.residual_authority,
        "control_period": core.control_period,
        "episodes": rows,
        "summary": summarize_episodes(rows),
    }
    if record:
        out["traces"] = np.stack(traces)
        out["funnel"] = np.stack(funnel)
        out["dt"] = core.control_period
    return out


#: The files ``evaluate`` writes (patterns; older sets without a manifest are cleaned by them).
LEGACY_FILES = ("results.json", "results.csv", "episode_*.png")


def write_results(
    res: dict[str, Any],
    out: str | Path,
    plots: bool = True,
    output_set: atomic.OutputSet | None = None,
) -> None:
    """``results.json``, ``results.csv`` and one PNG of true errors per episode, as one output
    set (:class:`~auv_formation_env.atomic.OutputSet`; with ``output_set`` the caller commits
    it)."""
    own = output_set is None
    oset = atomic.OutputSet(out, "evaluate", LEGACY_FILES) if own else output_set
    try:
        _write_results(res, oset.staging, plots)
        if own:
            oset.commit()
    finally:
        if own and not oset.committed:
            oset.abort()


def _write_results(res: dict[str, Any], out: Path, plots: bool) -> None:
    doc = {k: v for k, v in res.items() if k not in ("traces", "funnel")}
    atomic.write_text(out / "results.json", json.dumps(doc, indent=1, allow_nan=False))
    rows = [
        {"episode": k, "seed": r["seed"], **flat_metrics(r)} for k, r in enumerate(res["episodes"])
    ]
    atomic.write_csv(out / "results.csv", list(rows[0]), [list(r.values()) for r in rows])
    if plots and "traces" in res:
        from auv_formation_env.plotting import new_figure

        tr, fu = res["traces"], res["funnel"]
        t = (np.arange(tr.shape[0]) + 1) * res["dt"]
        for k in range(tr.shape[1]):
            fig = new_figure((12, 3.2))
            axes = fig.subplots(1, 3, sharex=True)
            for c, ax in enumerate(axes):
                for i in range(tr.shape[2]):
                    ax.plot(t, tr[:, k, i, c], lw=0.9, label=f"AUV{i + 1}")
                ax.plot(t, fu[:, k, 0, c, 0], "r:", lw=0.8)
                ax.plot(t, -fu[:, k, 0, c, 1], "r:", lw=0.8)
                ax.set_title(f"{'xyz'[c]} error [m]", fontsize=9)
                ax.set_xlabel("t [s]")
            axes[0].legend(fontsize=7)
            fig.suptitle(f"{res['policy']}: episode {k} (seed {res['episodes'][k]['seed']})")
            fig.tight_layout()
            atomic.save_figure(fig, out / f"episode_{k:03d}.png", dpi=90)


def add_policy_flags(p: argparse.ArgumentParser) -> None:
    """``--allow-pickle`` and ``--accept-default-settings`` (evaluate, benchmark)."""
    p.add_argument(
        "--allow-pickle",
        action="store_true",
        help="also load policies that are pickles (RLlib checkpoints, old files): they can run "
        "code; only for files you trust (default: refused)",
    )
    p.add_argument(
        "--accept-default-settings",
        action="store_true",
        help="let a learned policy without its training config.json act at the default "
        "residual authority and control period (default: such a policy is refused)",
    )


def build_parser(prog: str = "evaluate") -> argparse.ArgumentParser:
    from auv_formation_env.cli import HelpFormatter

    from .policy_io import PICKLE_WARNING

    p = argparse.ArgumentParser(
        prog=prog,
        description="Evaluate a policy: K episodes in one batched core, scored by the "
        "closed-loop runner's metrics (results.json, results.csv, one plot per episode).",
        epilog=PICKLE_WARNING
        + "\n\nexample:\n  "
        + prog
        + " --policy ppc-guarded --scenario paper --episodes 10 "
        "--seed 0 --out runs/eval",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--policy",
        required=True,
        help=f"a reference controller ({', '.join(sorted(CONTROLLERS))}), an SB3 model .zip "
        "or an RLlib checkpoint directory",
    )
    p.add_argument(
        "--scenario",
        default="paper",
        help="paper, randomized (the training distribution) or a scenario TOML file "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--episodes", type=int, default=10, help="number of episodes (default: %(default)s)"
    )
    p.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of the first episode; episode k gets seed + k (default: %(default)s)",
    )
    p.add_argument(
        "--horizon", type=float, default=None, help="episode length [s] (default: the scenario's)"
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output directory (results.json, results.csv, episode_*.png)",
    )
    p.add_argument(
        "--no-plots", action="store_true", help="skip the per-episode plots (default: drawn)"
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: one batched core; ray: one Ray task per episode (the distributed extra) "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address, e.g. ray://HEAD:10001 (backend ray; default: start Ray locally)",
    )
    add_policy_flags(p)
    return p


def result_key(args: argparse.Namespace) -> dict[str, Any]:
    """Everything an ``evaluate`` run's results depend on (:mod:`baselines.digest`): the
    policy (its file and training config by digest), the scenario's content, the episodes,
    seed, horizon, the plots asked for, the backend and the code."""
    from .digest import code_digest, policy_digest, scenario_digest

    policy = str(args.policy)
    config = None if policy in CONTROLLERS else policy_config_path(policy)
    return {
        "policy": policy_digest(policy, config),
        "scenario": {"name": str(args.scenario), "sha256": scenario_digest(args.scenario)},
        "episodes": args.episodes,
        "seed": args.seed,
        "horizon": args.horizon,
        "plots": not args.no_plots,
        "backend": args.backend,
        "accept_default_settings": args.accept_default_settings,
        "code": code_digest(),
    }


def main(argv=None, prog: str = "evaluate") -> int:
    args = build_parser(prog).parse_args(argv)
    done = args.out / "results.json"
    key = result_key(args)
    manifest = atomic.read_manifest(args.out, verify=True)
    if manifest is not None and manifest.get("command") == "evaluate" and done.exists():
        try:
            if json.loads(done.read_text()).get("key") == key:
                print(f"{done} is complete for these arguments; nothing to do")
                return 0
        except (OSError, ValueError, AttributeError):
            pass
    oset = atomic.OutputSet(args.out, "evaluate", LEGACY_FILES)  # --out writable: checked now
    try:
        return _run_main(args, key, oset)
    finally:
        if not oset.committed:
            oset.abort()


def _run_main(args: argparse.Namespace, key: dict[str, Any], oset: atomic.OutputSet) -> int:
    trust = dict(
        allow_pickle=args.allow_pickle, accept_default_settings=args.accept_default_settings
    )
    scenario, spec = args.scenario, None
    if scenario == "randomized":
        from .train import train_distribution

        scenario, spec = "paper", train_distribution()
    if args.backend == "ray":
        from .ray_backend import evaluate_ray

        res = evaluate_ray(
            args.policy, scenario, args.episodes, args.seed, args.horizon, spec,
            record=not args.no_plots, address=args.address, **trust,
        )  # fmt: skip
    else:
        res = evaluate(
            args.policy, scenario, args.episodes, args.seed, horizon=args.horizon, randomize=spec,
            record=not args.no_plots, **trust,
        )  # fmt: skip
    res["key"] = key
    write_results(res, args.out, plots=not args.no_plots, output_set=oset)
    oset.commit()
    s = res["summary"]
    print(
        f"{args.policy}: IAE total {s['iae_total']['mean']:.1f} "
        f"+- {s['iae_total']['ci95']:.1f} m s (held {s['iae_held_total']['mean']:.1f}), "
        f"funnel exits {s['funnel_exit_steps']['mean']:.0f}, "
        f"diverged {s['diverged']['mean']:.0%}, return {s['mean_return']['mean']:.1f} "
        f"-> {args.out}/results.json"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
