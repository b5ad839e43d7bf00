"""BenchMARL tasks ``auv/<tier>``: one per benchmark tier, on the batched TorchRL env.

    python -m baselines.benchmarl_tasks algorithm=mappo task=auv/paper
    python -m baselines.benchmarl_tasks algorithm=ippo task=auv/loss_50 seed=1
    python -m baselines.benchmarl_tasks algorithm=masac task=auv/n8 task.horizon=60

Needs the ``benchmarl`` extra (BenchMARL 1.5.2, which pins TorchRL < 0.12). The command is
BenchMARL's own hydra app (``benchmarl/run.py``: every ``algorithm=``, ``experiment.``,
``model=`` and ``seed=`` override of BenchMARL works) with the ``auv`` tasks added; at the end it
exports the trained actor to ``export=DIR`` (default ``<experiment folder>/policy``;
:func:`baselines.benchmarl_policy.export_policy`), which
:class:`~baselines.benchmarl_policy.BenchMARLPolicy` loads for evaluation.

Each task is :class:`auv_formation_env.torchrl_env.FormationTorchEnv` on the tier's scenario
(``baselines.config.fleet_scenario(tier.n_auv)``) with the tier's per-episode draws
(``tier.randomize``): the tier itself lives in :data:`baselines.benchmark.TIERS`, the task's
YAML (``baselines/benchmarl_conf/task/auv/<tier>.yaml``) names it and sets the episode
length and the residual's settings. Training seeds are BenchMARL's ``seed`` (formation ``b``
of a batch starts at ``seed + b``) and, for later episodes, draws below
:data:`baselines.config.TRAIN_SEED_HIGH`: never the validation seeds (from 5e8) nor the
benchmark's test seeds (from 1e9).
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Callable
from dataclasses import MISSING, asdict, dataclass
from pathlib import Path
from typing import Any

try:
    import benchmarl  # noqa: F401
except ImportError as exc:  # pragma: no cover - the message is the point
    raise ImportError(
        "baselines.benchmarl_tasks needs BenchMARL: pip install -e '.[benchmarl]' (after "
        "torch==2.13.0 on a CPU machine)"
    ) from exc

from benchmarl.environments import Task, TaskClass, task_config_registry
from torchrl.data import Composite
from torchrl.envs import EnvBase

from auv_formation_env.checks import is_count
from auv_formation_env.env_core import RewardConfig
from auv_formation_env.torchrl_env import GROUP, FormationTorchEnv

from .config import (
    REFERENCES,
    TRAIN_SEED_HIGH,
    fleet_scenario,
    reference_controller,
)

__all__ = ["CONF_DIR", "TASK_DIR", "AuvTask", "AuvTaskClass", "AuvTaskConfig", "main"]

#: The hydra config directory (``config.yaml`` and ``task/auv/<tier>.yaml``).
CONF_DIR = Path(__file__).parent / "benchmarl_conf"
#: The task YAML files, one per tier.
TASK_DIR = CONF_DIR / "task" / "auv"


@dataclass
class AuvTaskConfig:
    """The settings of an ``auv`` task (its YAML file; hydra checks the types).

    Attributes:
        tier: the benchmark tier (a key of :data:`baselines.benchmark.TIERS`): scenario, N and
            per-episode draws.
        horizon: episode length [s] (the benchmark's standard suite: 300 s).
        control_period: agent control period [s].
        residual_authority: residual scale, a fraction of each channel's limit.
        reference: the reference controller under the residual (``guarded`` or ``paper``).
        state: put the global state under ``"state"`` (MAPPO's and MASAC's critics read it).
        reward_abs: ``RewardConfig.w_abs`` [1/m], the IAE's integrand in the reward (the SB3
            baselines' ``--reward-abs``); 0, the envs' reward, by default.
        reward_team: ``RewardConfig.team``, the formation's mean reward's share in each AUV's,
            in ``[0, 1]``; 0 by default.
    """

    tier: str = MISSING
    horizon: float = 300.0
    control_period: float = 0.1
    residual_authority: float = 0.2
    reference: str = "guarded"
    state: bool = True
    reward_abs: float = 0.0
    reward_team: float = 0.0


def _checked(name: str, config: dict[str, Any]) -> dict[str, Any]:
    from .benchmark import TIERS

    known = {f for f in AuvTaskConfig.__dataclass_fields__}
    extra = sorted(set(config) - known)
    if extra:
        raise ValueError(f"task auv/{name}: unknown settings {extra}; known: {sorted(known)}")
    cfg = asdict(AuvTaskConfig(**config))
    if cfg["tier"] not in TIERS:
        raise ValueError(f"task auv/{name}: tier {cfg['tier']!r} is not one of {sorted(TIERS)}")
    if cfg["reference"] not in REFERENCES:
        raise ValueError(f"task auv/{name}: reference must be one of {sorted(REFERENCES)}")
    for k in ("horizon", "control_period", "residual_authority"):
        if not float(cfg[k]) > 0:
            raise ValueError(f"task auv/{name}: {k} must be > 0, got {cfg[k]!r}")
    try:
        RewardConfig(w_abs=float(cfg["reward_abs"]), team=float(cfg["reward_team"]))
    except ValueError as exc:
        raise ValueError(f"task auv/{name}: {exc}") from None
    return cfg


class AuvTaskClass(TaskClass):
    """A benchmark tier as a BenchMARL task (one agent group ``"auv"``, continuous actions)."""

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, _checked(name.lower(), dict(config or {})))

    def tier(self):
        from .benchmark import TIERS

        return TIERS[self.config["tier"]]

    def env_settings(self) -> dict[str, Any]:
        """What the policy acts under, as :func:`baselines.evaluate.policy_env_settings`
        returns it."""
        c = self.config
        return {
            "residual_authority": float(c["residual_authority"]),
            "control_period": float(c["control_period"]),
            "reference": c["reference"],
        }

    def make_env(self, num_envs: int, seed: int | None = 0, device: Any = "cpu"):
        """The task's :class:`FormationTorchEnv` of ``num_envs`` formations, seeded."""
        c, tier = self.config, self.tier()
        if not is_count(num_envs):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        seed = 0 if seed is None else int(seed)
        if seed + int(num_envs) > TRAIN_SEED_HIGH:
            raise ValueError(
                f"seed {seed} with {num_envs} formations reaches the validation and test seeds "
                f"(from {TRAIN_SEED_HIGH:.0f}); train with a smaller seed"
            )
        env = FormationTorchEnv(
            num_envs=int(num_envs),
            state=bool(c["state"]),
            device=device,
            scenario=fleet_scenario(tier.n_auv),
            randomize=copy.deepcopy(tier.randomize),
            horizon=float(c["horizon"]),
            control_period=float(c["control_period"]),
            residual_authority=float(c["residual_authority"]),
            controller=reference_controller(c["reference"]),
            episode_seed_high=TRAIN_SEED_HIGH,  # later episodes below the validation seeds
            reward=RewardConfig(w_abs=float(c["reward_abs"]), team=float(c["reward_team"])),
        )
        env.set_seed(seed)
        return env

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("the auv tasks have continuous actions only")
        return lambda: self.make_env(num_envs, seed, device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(_base(env).core.max_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"auv_{i}" for i in range(_base(env).n_agents)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        # the actor's and critic's inputs: the observation only (the mask is all True and the
        # info keys are not inputs)
        spec = env.full_observation_spec_unbatched.clone()
        for key in ((GROUP, "mask"), (GROUP, "info"), "state"):
            if key in spec.keys(True):
                del spec[key]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        return Composite({GROUP: Composite(info=spec[GROUP, "info"], shape=spec[GROUP].shape)})

    def state_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched
        return Composite(state=spec["state"].clone()) if "state" in spec.keys() else None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "auv"

    @staticmethod
    def log_info(batch) -> dict[str, float]:
        """The collected batch's mean absolute true error [m] (BenchMARL logs the mean of each
        info key itself, of the signed error too)."""
        err = batch.get("next").get((GROUP, "info", "true_error"), None)
        return {} if err is None else {"collection/auv/true_error_abs": float(err.abs().mean())}


def _base(env: EnvBase) -> FormationTorchEnv:
    while not isinstance(env, FormationTorchEnv):
        env = env.base_env
    return env


class AuvTask(Task):
    """The ``auv`` tasks: one per tier of :data:`baselines.benchmark.TIERS` (a test keeps the
    two lists equal). ``AuvTask.PAPER.get_from_yaml()`` reads ``task/auv/paper.yaml``."""

    PAPER = None
    LONG_DELAYS = None
    LOSS_20 = None
    LOSS_50 = None
    CURRENTS_3X = None
    N8 = None
    N16 = None
    COMBINED = None

    @staticmethod
    def associated_class():
        return AuvTaskClass

    def get_from_yaml(self, path: str | None = None) -> AuvTaskClass:
        from benchmarl.utils import _read_yaml_config

        path = TASK_DIR / f"{self.name.lower()}.yaml" if path is None else path
        return self.get_task(config=_read_yaml_config(str(path)))


def _register() -> None:
    """Make ``task=auv/<tier>`` known to BenchMARL's hydra loader and config store."""
    for task in AuvTask:
        task_config_registry[f"auv/{task.name.lower()}"] = task
    try:
        from hydra.core.config_store import ConfigStore
    except ImportError:  # pragma: no cover - hydra is a dependency of BenchMARL
        return
    ConfigStore.instance().store(name="auv_task_config", group="task", node=AuvTaskConfig)


_register()


def main(argv: list[str] | None = None) -> None:
    """BenchMARL's hydra app with the ``auv`` tasks; exports the actor at the end."""
    import hydra
    from benchmarl.hydra_config import (
        load_algorithm_config_from_hydra,
        load_experiment_config_from_hydra,
        load_model_config_from_hydra,
    )
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from .benchmarl_policy import export_policy

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]

    @hydra.main(version_base=None, config_path=str(CONF_DIR), config_name="config")
    def run(cfg) -> None:
        from benchmarl.experiment import Experiment

        task_name = HydraConfig.get().runtime.choices.task
        env_name, _, inner = task_name.partition("/")
        if env_name != "auv" or task_name not in task_config_registry:
            raise SystemExit(f"task {task_name!r} is not an auv task ({_names()})")
        print(f"\nAlgorithm: {HydraConfig.get().runtime.choices.algorithm}, Task: {task_name}")
        print(OmegaConf.to_yaml(cfg))
        task = task_config_registry[task_name].get_task(OmegaConf.to_container(cfg.task))
        experiment = Experiment(
            task=task,
            algorithm_config=load_algorithm_config_from_hydra(cfg.algorithm),
            model_config=load_model_config_from_hydra(cfg.model),
            critic_model_config=load_model_config_from_hydra(cfg.critic_model),
            seed=cfg.seed,
            config=load_experiment_config_from_hydra(cfg.experiment),
        )
        experiment.run()
        dest = cfg.get("export") or Path(experiment.folder_name) / "policy"
        out = export_policy(experiment, dest)
        print(f"policy exported to {out} (baselines.benchmarl_policy.BenchMARLPolicy loads it)")

    run()


def _names() -> str:
    return ", ".join(f"auv/{t.name.lower()}" for t in AuvTask)


if __name__ == "__main__":
    main()
