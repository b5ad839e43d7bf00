"""RLlib PPO on the PettingZoo ParallelEnv (optional extra ``distributed``).

    python -m baselines.rllib_ppo --iterations 2 --out runs/rllib

One policy shared by all AUVs (default), or ``--per-role``: one policy per AUV. The checkpoint
directory is loadable by ``auv-formation evaluate --policy DIR --allow-pickle`` (through
:class:`RLlibPolicy`; RLlib checkpoints are pickles, so loading one can run code: only for
directories you trust). Its ``config.json`` records the env settings the policy acts under.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["train_rllib", "RLlibPolicy", "main"]

ENV_NAME = "auv_formation_parallel"


def _register(env_config: dict) -> None:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    import auv_formation_env as afe

    register_env(ENV_NAME, lambda cfg: ParallelPettingZooEnv(afe.parallel_env(**cfg)))


def build_config(env_config: dict, per_role: bool, seed: int, n_auv: int = 4):
    from ray.rllib.algorithms.ppo import PPOConfig

    if per_role:
        policies = {f"auv_{i + 1}" for i in range(n_auv)}

        def mapping(agent_id, *args, **kwargs):
            return agent_id
    else:
        policies = {"shared"}

        def mapping(agent_id, *args, **kwargs):
            return "shared"

    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .multi_agent(policies=policies, policy_mapping_fn=mapping)
        .env_runners(num_env_runners=0, rollout_fragment_length=100)
        .training(train_batch_size_per_learner=400, minibatch_size=200, num_epochs=2)
        .debugging(seed=seed)
    )


def train_rllib(
    out: str | Path,
    iterations: int = 2,
    per_role: bool = False,
    seed: int = 0,
    env_config: dict | None = None,
) -> Path:
    """Train, save a checkpoint into ``out`` and return its path."""
    import ray

    env_config = {"horizon": 20.0} if env_config is None else env_config
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    _register(env_config)
    algo = build_config(env_config, per_role, seed).build_algo()
    for k in range(iterations):
        res = algo.train()
        ret = res.get("env_runners", {}).get("episode_return_mean", float("nan"))
        print(f"iteration {k + 1}: episode return mean {ret}")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    algo.save_to_path(str(out))
    (out / "AUV_FORMATION_RLLIB").write_text("shared" if not per_role else "per_role")
    # the env settings the policy acts under, where evaluate reads them (policy_env_settings)
    from .config import TrainConfig

    defaults = TrainConfig()
    TrainConfig(
        scenario="paper",
        out=str(out),
        seed=seed,
        horizon=float(env_config.get("horizon", 300.0)),
        control_period=float(env_config.get("control_period", defaults.control_period)),
        residual_authority=float(env_config.get("residual_authority", defaults.residual_authority)),
        tensorboard=False,
    ).save(out / "config.json")
    algo.stop()
    return out


class RLlibPolicy:
    """An RLlib checkpoint as a ``predict(obs, deterministic)`` policy for ``evaluate``:
    observations ``(B * N, D)`` in slot order (formation-major, AUV ``i`` at ``i``)."""

    def __init__(self, path: str | Path, n_auv: int | None = None) -> None:
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(path)
        kind = (path / "AUV_FORMATION_RLLIB").read_text().strip()
        base = path / "learner_group" / "learner" / "rl_module"
        names = (
            ["shared"] if kind == "shared" else sorted(p.name for p in base.iterdir() if p.is_dir())
        )
        self.modules = {n: RLModule.from_checkpoint(str(base / n)) for n in names}
        self.kind = kind
        self.n_auv = n_auv
        mod = next(iter(self.modules.values()))
        self.observation_space = mod.observation_space
        self.action_space = mod.action_space

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        import torch

        obs = np.asarray(obs, dtype=np.float32)
        out = np.zeros((obs.shape[0], 3), dtype=np.float32)
        slots = np.arange(obs.shape[0]) % (self.n_auv or 1)
        for name, mod in self.modules.items():
            sel = (
                np.ones(obs.shape[0], bool) if self.kind == "shared" else slots == int(name[4:]) - 1
            )
            with torch.no_grad():
                fwd = mod.forward_inference({"obs": torch.from_numpy(obs[sel])})
            logits = fwd["action_dist_inputs"].numpy()
            out[sel] = np.clip(logits[:, :3], -1.0, 1.0)  # the Gaussian's mean
        return out, None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--per-role", action="store_true", help="one policy per AUV")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=float, default=20.0)
    args = p.parse_args(argv)
    path = train_rllib(
        args.out, args.iterations, args.per_role, args.seed, {"horizon": args.horizon}
    )
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
