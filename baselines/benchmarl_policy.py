"""A BenchMARL policy as an SB3-like policy, for :mod:`baselines.evaluate` (torch only).

:func:`export_policy` writes the actor of a trained BenchMARL experiment (IPPO, MAPPO, MASAC:
an MLP whose outputs are the location and scale of a (tanh-)normal action) into a directory:

- ``AUV_FORMATION_BENCHMARL``: the marker (as ``AUV_FORMATION_RLLIB`` marks an RLlib one);
- ``policy.pt``: the MLP's weights, a dict of tensors (loaded with ``weights_only=True``:
  nothing is unpickled);
- ``policy.json``: the architecture, the algorithm and task, and the env settings the policy
  acted under (residual authority, control period, reference controller).

:class:`BenchMARLPolicy` loads that directory without BenchMARL or TorchRL and acts as
BenchMARL's deterministic policy does in its evaluation: the tanh of the normal's location
(``use_tanh_normal``, BenchMARL's default) or the location clipped to ``[-1, 1]``. It has
SB3's ``predict(obs, deterministic=True)`` and ``observation_space`` / ``action_space``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env import atomic

__all__ = [
    "MARKER",
    "FORMAT",
    "BenchMARLPolicy",
    "export_policy",
    "exported_env_settings",
    "is_benchmarl_policy",
]

#: The file that marks an exported BenchMARL policy directory.
MARKER = "AUV_FORMATION_BENCHMARL"
#: The version of the layout of ``policy.json`` and ``policy.pt``.
FORMAT = 1
#: Activations without parameters the export understands (``torch.nn`` class names).
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Mish")


def is_benchmarl_policy(path: str | Path) -> bool:
    """Whether ``path`` is a directory written by :func:`export_policy`."""
    return (Path(path) / MARKER).is_file()


def exported_env_settings(path: str | Path) -> dict[str, Any]:
    """The env settings an exported policy acted under (``policy.json``'s ``env_settings``:
    ``residual_authority``, ``control_period`` [s], ``reference``), read without torch;
    ``ValueError`` naming the file when it cannot be read."""
    try:
        return dict(json.loads((Path(path) / "policy.json").read_text())["env_settings"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"cannot read the BenchMARL export's policy.json in {path}: {exc}"
        ) from exc


def _actor_mlp(experiment: Any, group: str):
    """The ``MultiAgentMLP`` of the group's actor and whether the actor is a TanhNormal."""
    from torchrl.modules import MultiAgentMLP

    actor = experiment.group_policies[group]
    mlps = [m for m in actor.modules() if isinstance(m, MultiAgentMLP)]
    if len(mlps) != 1:
        raise ValueError(
            f"the actor of group {group!r} has {len(mlps)} MultiAgentMLP modules, not one: "
            "export_policy handles BenchMARL's mlp model only (model=layers/mlp)"
        )
    return mlps[0]


def export_policy(
    experiment: Any, out: str | Path, env_settings: dict[str, Any] | None = None
) -> Path:
    """Write the actor of a BenchMARL ``experiment`` on an ``auv`` task into ``out``.

    ``env_settings`` default to the task's (``residual_authority``, ``control_period``,
    ``reference``). Returns ``out``.

    Raises:
        ValueError: the actor is not BenchMARL's MLP (``model=layers/mlp``) with a parameterless
            activation and no normalisation layers, or the task is not an ``auv`` task.
    """
    import torch

    from auv_formation_env.torchrl_env import GROUP

    task = experiment.task
    if env_settings is None:
        if not hasattr(task, "env_settings"):
            raise ValueError(f"{task!r} is not an auv task; pass env_settings")
        env_settings = task.env_settings()
    mcfg = experiment.model_config
    act = getattr(mcfg, "activation_class", None)
    act_name = getattr(act, "__name__", str(act))
    if act_name not in ACTIVATIONS or getattr(mcfg, "activation_kwargs", None):
        raise ValueError(f"activation {act_name!r} with kwargs is not exportable; use one of "
                         f"{ACTIVATIONS} without activation_kwargs")  # fmt: skip
    if getattr(mcfg, "norm_class", None) is not None:
        raise ValueError("an MLP with norm_class is not exportable (norm_class: null)")
    if getattr(mcfg, "layer_class", torch.nn.Linear) is not torch.nn.Linear:
        raise ValueError("only layer_class torch.nn.Linear is exportable")
    mlp = _actor_mlp(experiment, GROUP)
    shared = bool(mlp.share_params)
    if getattr(mlp, "centralised", getattr(mlp, "centralized", False)):
        raise ValueError("a centralised actor is not exportable (each AUV acts on its own obs)")
    weights = {}
    for k, v in mlp.state_dict().items():
        if (
            isinstance(v, torch.Tensor)
            and k.startswith("params.")
            and not k.startswith("params.__")
        ):
            weights[k[len("params.") :]] = v.detach().to("cpu", torch.float32).clone()
    layers = sorted({int(k.split(".")[0]) for k in weights})
    if any(f"{i}.weight" not in weights or f"{i}.bias" not in weights for i in layers):
        raise ValueError(f"unexpected MLP parameters: {sorted(weights)}")
    algo = experiment.algorithm_config
    meta = {
        "format": FORMAT,
        "algorithm": type(algo).__name__.removesuffix("Config").lower(),
        "task": f"auv/{task.name.lower()}",
        "task_config": dict(task.config),
        "seed": int(experiment.seed),
        "frames": int(getattr(experiment, "total_frames", 0)),
        "n_agents": int(mlp.n_agents),
        "obs_dim": int(weights[f"{layers[0]}.weight"].shape[-1]),
        "action_dim": int(weights[f"{layers[-1]}.weight"].shape[-2]) // 2,
        "layers": layers,
        "activation": act_name,
        "share_params": shared,
        "tanh_normal": bool(getattr(algo, "use_tanh_normal", True)),
        "env_settings": dict(env_settings),
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(weights, buf)
    atomic.write_bytes(out / "policy.pt", buf.getvalue())
    atomic.write_text(out / "policy.json", json.dumps(meta, indent=1, allow_nan=False))
    atomic.write_text(out / MARKER, f"BenchMARL policy, format {FORMAT}\n")
    return out


class BenchMARLPolicy:
    """An exported BenchMARL actor (:func:`export_policy`) with SB3's ``predict``.

    ``predict(obs (M, D))`` maps each row through the shared MLP; with per-agent parameters
    (``share_policy_params: False``) the rows are ``(formation, AUV)`` in C order and
    :attr:`n_auv` must be the formation size (evaluate sets it).

    Attributes:
        observation_space, action_space: gymnasium ``Box`` spaces ``(D,)`` and ``(3,)``.
        meta: ``policy.json``'s content.
        env_settings: ``residual_authority``, ``control_period`` [s] and ``reference`` the
            policy was trained under.
        n_auv: the formation size (None until set; checked against the training N for
            per-agent parameters).
    """

    def __init__(self, path: str | Path) -> None:
        import gymnasium
        import torch

        path = Path(path)
        if not is_benchmarl_policy(path):
            raise ValueError(f"{str(path)!r} is not a BenchMARL policy directory (no {MARKER})")
        self.meta = json.loads((path / "policy.json").read_text())
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{path}: policy format {self.meta.get('format')!r}, not {FORMAT}")
        if self.meta["activation"] not in ACTIVATIONS:
            raise ValueError(f"{path}: unknown activation {self.meta['activation']!r}")
        self._w = torch.load(path / "policy.pt", map_location="cpu", weights_only=True)
        self._act = getattr(torch.nn, self.meta["activation"])()
        d, a = int(self.meta["obs_dim"]), int(self.meta["action_dim"])
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (a,), np.float32)
        self.env_settings = dict(self.meta["env_settings"])
        self.n_auv: int | None = None
        self.path = path

    def _forward(self, x):
        import torch

        layers = self.meta["layers"]
        shared = self.meta["share_params"]
        for j, i in enumerate(layers):
            w, b = self._w[f"{i}.weight"], self._w[f"{i}.bias"]
            if shared:
                x = torch.nn.functional.linear(x, w, b)
            else:  # x (B, N, in), w (N, out, in)
                x = torch.einsum("bni,noi->bno", x, w) + b
            if j < len(layers) - 1:
                x = self._act(x)
        return x

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:  # fmt: skip
        """The actions ``(M, 3)`` of the observations ``(M, D)`` (float32), and None."""
        import torch

        if not deterministic:
            raise ValueError("BenchMARLPolicy acts deterministically only (deterministic=True)")
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.observation_space.shape[0]:
            raise ValueError(
                f"observations of shape {obs.shape}, the policy takes (M, "
                f"{self.observation_space.shape[0]})"
            )
        x = torch.from_numpy(obs)
        if not self.meta["share_params"]:
            n = self.meta["n_agents"]
            if self.n_auv is not None and self.n_auv != n:
                raise ValueError(f"a policy with per-AUV parameters for N = {n}, used on N = "
                                 f"{self.n_auv}")  # fmt: skip
            if obs.shape[0] % n:
                raise ValueError(f"{obs.shape[0]} rows are not formations of {n} AUVs")
            x = x.reshape(-1, n, obs.shape[1])
        with torch.no_grad():
            out = self._forward(x).reshape(obs.shape[0], -1)
        loc = out[:, : self.action_space.shape[0]]
        act = torch.tanh(loc) if self.meta["tanh_normal"] else loc.clamp(-1.0, 1.0)
        return act.numpy().astype(np.float32), None
