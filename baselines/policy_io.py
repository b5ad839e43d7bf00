"""Loading policies and training state without running code from the files, and the settings
a learned policy acts under.

:func:`load_policy` loads any policy file (an SB3 ``.zip`` or an RLlib checkpoint directory);
:func:`policy_env_settings` reads the residual authority and control period it was trained with
from the training ``config.json`` beside it (:func:`policy_config_path`), and
:func:`check_policy_spaces` checks that its spaces fit the environment.

Stable-baselines3 saves a model as a zip whose ``data`` member stores some entries (the policy
class, the spaces, the schedules, buffers of the last rollout) as cloudpickles: ``PPO.load``
unpickles them, so a crafted ``model.zip`` runs any code it likes. :func:`load_sb3` reads the
zip itself and hands SB3 a replacement for every pickled entry (``custom_objects``), built from
the plain JSON beside it (shapes, dtypes, bounds, constant schedules) or from the environment;
SB3 then loads only JSON and tensors (``torch.load(weights_only=True)``). An entry it cannot
rebuild is refused, never unpickled. The reward-normalisation statistics and SAC's replay buffer
are written as JSON and ``.npz`` (no pickle) by :mod:`baselines.train`.

What still unpickles, and only with ``allow_pickle=True`` (``--allow-pickle``): RLlib checkpoint
directories, the ``.pkl`` statistics and replay buffers of older runs, and a model whose
pickled entries cannot be rebuilt. Pass it only for files you trust (your own runs, the shipped
policies).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.env_core import OWN, SLOT, SLOT_ORACLE, obs_slots

from .benchmarl_policy import exported_env_settings, is_benchmarl_policy
from .config import TIERS, TrainConfig
from .rundir import checkpoint_info

__all__ = [
    "PICKLE_WARNING",
    "UnsafePolicyError",
    "SpaceMismatchError",
    "MissingPolicyConfigError",
    "add_policy_flags",
    "load_policy",
    "check_policy_spaces",
    "policy_config_path",
    "policy_env_settings",
    "policy_sizes",
    "policy_train_config",
    "env_settings",
    "load_sb3",
    "sb3_algo",
    "save_vecnormalize",
    "load_vecnormalize",
    "save_replay_buffer",
    "load_replay_buffer",
]

#: The warning of every command that loads a policy (in its ``--help``).
PICKLE_WARNING = (
    "Security: RL policy files can run code when loaded. SB3 .zip files are loaded without "
    "unpickling anything (their pickled entries are rebuilt from plain data, or the file is "
    "refused); RLlib checkpoints and .pkl files are pickles and load only with --allow-pickle: "
    "pass it only for files you trust (your own runs, the shipped policies)."
)

#: Largest policy file read, and largest total uncompressed size of its members [bytes].
MAX_POLICY_BYTES = 1 << 30

#: Pickled entries of an SB3 model that only hold the state of the last rollout: dropped.
_DROPPED = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
    "rollout_buffer_class",
    "replay_buffer_class",
    "action_noise",
)


class UnsafePolicyError(ValueError):
    """A policy file that can only be loaded by unpickling it (refused without
    ``allow_pickle``)."""


def _read_zip(path: Path) -> bytes:
    if not path.is_file():
        raise FileNotFoundError(f"no policy file {str(path)!r}")
    size = path.stat().st_size
    if size > MAX_POLICY_BYTES:
        raise ValueError(f"policy file {str(path)!r} is {size} bytes; at most {MAX_POLICY_BYTES}")
    raw = path.read_bytes()
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as z:
            total = sum(i.file_size for i in z.infolist())
            if total > MAX_POLICY_BYTES:
                raise ValueError(f"policy file {str(path)!r} unpacks to {total} bytes")
            if "data" not in z.namelist():
                raise ValueError(f"{str(path)!r} is not an SB3 model (no 'data' member)")
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{str(path)!r} is not an SB3 model zip: {exc}") from exc
    return raw


def _data(raw: bytes, path: Path) -> dict[str, Any]:
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        try:
            data = json.loads(z.read("data"))
        except ValueError as exc:
            raise ValueError(f"{str(path)!r}: its 'data' member is not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{str(path)!r}: its 'data' member is not a JSON object")
    return data


#: The policy class module of each algorithm a model file may hold (its ``policy_class``).
_POLICY_MODULES = {
    "ppo": "stable_baselines3.common.policies",
    "sac": "stable_baselines3.sac.policies",
    "recurrent_ppo": "sb3_contrib.common.recurrent.policies",
}


def sb3_algo(data: dict[str, Any]) -> str:
    """``"ppo"``, ``"sac"`` or ``"recurrent_ppo"`` (sb3-contrib's ``RecurrentPPO``) from a
    model's plain ``policy_class`` entry."""
    pc = data.get("policy_class")
    module = str(pc.get("__module__", "")) if isinstance(pc, dict) else ""
    if module.startswith("sb3_contrib.common.recurrent"):
        return "recurrent_ppo"
    return "sac" if ".sac." in module else "ppo"


def sb3_class(algo: str):
    """The SB3 (or sb3-contrib) algorithm class of ``algo``; ``ValueError`` naming the extra
    when sb3-contrib is missing for ``"recurrent_ppo"``."""
    if algo == "recurrent_ppo":
        try:
            from sb3_contrib import RecurrentPPO
        except ImportError as exc:
            raise ValueError(
                "a recurrent_ppo policy needs sb3-contrib (pip install 'auv-formation-env[rl]')"
            ) from exc
        return RecurrentPPO
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[algo]


def is_recurrent(model: Any) -> bool:
    """``model`` keeps a hidden state between calls (sb3-contrib's ``RecurrentPPO``): its
    ``predict`` takes ``state`` and ``episode_start``."""
    return type(model).__name__ == "RecurrentPPO"


def _literal_list(text: Any, what: str) -> list[float]:
    if isinstance(text, list) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in text
    ):
        return [float(v) for v in text]
    if not isinstance(text, str):
        raise ValueError(f"{what} is not stored as numbers")
    body = text.strip().strip("[]").replace("\n", " ")
    if "..." in body:
        raise ValueError(f"{what} is stored abbreviated")
    try:
        return [float(v) for v in body.split()]
    except ValueError as exc:
        raise ValueError(f"{what} is not a list of numbers: {text[:60]!r}") from exc


class SpaceMismatchError(ValueError):
    """A stored model's space does not fit the environment it is loaded for."""


#: At most this many numbers in a stored space, and this many network parameters (200 MB of
#: float32) in a policy loaded from a file: checked from the file's settings before anything is
#: allocated (a crafted 190 KB zip asked for 14 GB).
MAX_SPACE_SIZE = 1_000_000
MAX_POLICY_PARAMETERS = 50_000_000


def _arch_lists(arch: Any, what: str) -> list[list[int]]:
    """The layer widths of each network of an SB3 ``net_arch`` (a list: shared by the actor and
    the critic; a dict of lists: one per network)."""
    nets = [list(arch), list(arch)] if isinstance(arch, (list, tuple)) else None
    if isinstance(arch, dict):
        nets = [list(v) for v in arch.values() if isinstance(v, (list, tuple))]
    if nets is None:
        raise ValueError(f"{what}'s net_arch must be a list or a dict of lists, got {arch!r}")
    for net in nets:
        if not all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in net):
            raise ValueError(f"{what}'s net_arch must hold integers >= 1, got {arch!r}")
    return nets


def parameter_count(data: dict[str, Any], what: str) -> int:
    """An upper estimate of the network parameters a stored SB3 model's settings (``data``)
    make: every network of its ``net_arch`` from the observation (and action, for critics) to
    one output of the action's or one value; SAC's two critics counted twice."""

    def size(key: str) -> int:
        entry = data.get(key)
        shape = entry.get("_shape") if isinstance(entry, dict) else None
        dims = _literal_list(shape, f"{what} {key} shape") if shape is not None else [1.0]
        n = 1
        for d in dims:
            n *= max(int(d), 0)
        if n > MAX_SPACE_SIZE:
            raise ValueError(f"{what}'s {key} has {n:,} numbers; at most {MAX_SPACE_SIZE:,}")
        return n

    obs, act = size("observation_space"), size("action_space")
    kwargs = data.get("policy_kwargs")
    arch = kwargs.get("net_arch", [64, 64]) if isinstance(kwargs, dict) else [64, 64]
    if isinstance(kwargs, dict) and ":serialized:" in kwargs:
        arch = [64, 64]  # unreadable without unpickling: refused elsewhere unless trusted
    total = 0
    for net in (
        _arch_lists(arch, what) * 2
    ):  # (SAC: two critics; PPO: counted twice, an upper bound)
        prev = obs + act
        for w in net:
            total += (prev + 1) * w
            prev = w
        total += (prev + 1) * max(act, 1)
    return total


def _box(entry: dict[str, Any], what: str, env_space: Any = None):
    """A Box rebuilt from a pickled space's plain fields (``_shape``, ``dtype``, ``low``,
    ``high``); the environment's own space when given (its shape must match)."""
    from gymnasium import spaces

    if ":type:" in entry and "spaces.box.Box" not in str(entry[":type:"]):
        raise ValueError(f"{what} is a {entry[':type:']}, not a Box")
    shape = tuple(int(v) for v in _literal_list(entry.get("_shape"), f"{what} shape"))
    if any(d < 0 for d in shape) or int(np.prod(shape, dtype=object)) > MAX_SPACE_SIZE:
        raise ValueError(f"{what} has shape {shape}; at most {MAX_SPACE_SIZE:,} numbers")
    if env_space is not None:
        if tuple(env_space.shape) != shape:
            raise SpaceMismatchError(
                f"the model's {what} has shape {shape}, the environment's {env_space.shape}: "
                "it was trained on another observation or action layout (another number of "
                "neighbour slots?)"
            )
        return env_space
    dtype = np.dtype(str(entry.get("dtype", "float32")))
    bounds = []
    for side in ("low", "high"):
        rep = entry.get(f"{side}_repr")
        text = rep if isinstance(rep, str) and rep != "None" else entry.get(side)
        vals = _literal_list(text, f"{what} {side}")
        if len(vals) == 1:
            bounds.append(np.full(shape, vals[0]))
        elif len(vals) == int(np.prod(shape)):
            bounds.append(np.asarray(vals).reshape(shape))
        else:
            raise ValueError(f"{what} {side} has {len(vals)} values for shape {shape}")
    return spaces.Box(bounds[0].astype(dtype), bounds[1].astype(dtype), shape, dtype)


_CONSTANT = re.compile(r"ConstantSchedule\(val=([-+0-9.eE]+|inf|nan)\)")


def _constant(entry: dict[str, Any], what: str, training: bool) -> float:
    m = _CONSTANT.fullmatch(str(entry.get("value_schedule", "")))
    if m is None:
        if training:
            raise ValueError(f"{what} is not a constant schedule")
        return 0.0  # not used to predict
    return float(m.group(1))


def _replacements(
    data: dict[str, Any], algo: str, env: Any, training: bool, train_freq: int
) -> dict[str, Any]:
    """A replacement for every pickled entry of ``data`` (``ValueError`` naming one that has
    none)."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
    from stable_baselines3.sac.policies import SACPolicy

    if algo == "recurrent_ppo":
        from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

        classes = {"recurrent_ppo": RecurrentActorCriticPolicy}
    else:
        classes = {"ppo": ActorCriticPolicy, "sac": SACPolicy}

    out: dict[str, Any] = {}
    for key, entry in data.items():
        if not (isinstance(entry, dict) and ":serialized:" in entry):
            continue
        if key == "policy_class":
            if entry.get("__module__") != _POLICY_MODULES[algo]:
                raise ValueError(f"its policy class comes from {entry.get('__module__')!r}")
            out[key] = classes[algo]
        elif key in ("observation_space", "action_space"):
            space = None if env is None else getattr(env, key)
            out[key] = _box(entry, key, space)
        elif key in ("lr_schedule", "clip_range", "clip_range_vf"):
            out[key] = _constant(entry, key, training)
        elif key == "train_freq":
            out[key] = TrainFreq(int(train_freq), TrainFrequencyUnit.STEP)
        elif key in _DROPPED:
            out[key] = None
        else:
            raise ValueError(f"its entry {key!r} is a pickle this loader cannot rebuild")
    return out


def load_sb3(
    path: str | Path,
    algo: str | None = None,
    env: Any = None,
    allow_pickle: bool = False,
    training: bool = False,
    train_freq: int = 1,
    **kwargs: Any,
):
    """An SB3 PPO or SAC model (or sb3-contrib's RecurrentPPO) from ``path`` on the CPU,
    without unpickling anything.

    Args:
        path: the model ``.zip``.
        algo: ``"ppo"``, ``"sac"`` or ``"recurrent_ppo"`` (default: from the file).
        env: the environment to attach (training; its spaces replace the stored ones).
        allow_pickle: load as SB3 does, unpickling the file's entries (trusted files only).
        training: the model will be trained on: its schedules must be recoverable.
        train_freq: SAC's ``train_freq`` [steps] (a pickled entry of the file).
        **kwargs: passed to ``load`` (``tensorboard_log`` ...).

    Raises:
        UnsafePolicyError: an entry can only be unpickled (and ``allow_pickle`` is False).
        ValueError: not an SB3 model, or of another algorithm than ``algo``.
    """
    path = Path(path)
    raw = _read_zip(path)
    data = _data(raw, path)
    stored = sb3_algo(data)
    if algo is not None and algo != stored:
        raise ValueError(f"{str(path)!r} is a {stored} model, not {algo}")
    cls = sb3_class(stored)
    n = parameter_count(data, repr(str(path)))
    if n > MAX_POLICY_PARAMETERS:
        raise ValueError(
            f"{str(path)!r} would allocate about {n:,} network parameters "
            f"({4 * n / 2**30:.1f} GiB); at most {MAX_POLICY_PARAMETERS:,} are loaded"
        )
    custom = None
    if not allow_pickle:
        try:
            custom = _replacements(data, stored, env, training, train_freq)
        except SpaceMismatchError as exc:  # not a pickle problem: --allow-pickle would not help
            raise SpaceMismatchError(f"{str(path)!r} does not fit: {exc}") from None
        except ValueError as exc:
            raise UnsafePolicyError(
                f"{str(path)!r} cannot be loaded without unpickling it ({exc}); pass "
                "--allow-pickle (allow_pickle=True) only if you trust the file"
            ) from exc
    kwargs.setdefault("device", "cpu")
    return cls.load(io.BytesIO(raw), env=env, custom_objects=custom, **kwargs)


# ----------------------------------------------------------------------- policies


def add_policy_flags(p: argparse.ArgumentParser) -> None:
    """``--allow-pickle``, ``--accept-default-settings`` and ``--extrapolate`` (evaluate,
    benchmark)."""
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
    p.add_argument(
        "--extrapolate",
        action="store_true",
        help="apply a learned residual also on formation sizes its training never had (default: "
        "there its residual is off and the reference acts alone, since a residual trained on "
        "4 AUVs harms 16)",
    )


def load_policy(path: str | Path, allow_pickle: bool = False):
    """An SB3 model from a ``.zip`` (PPO or SAC) on the CPU, loaded without unpickling anything
    (:func:`load_sb3`), a BenchMARL export directory (:mod:`baselines.benchmarl_policy`,
    weights only), or an RLlib checkpoint directory of :mod:`baselines.rllib_ppo`, which is a
    pickle and loads only with ``allow_pickle``.

    Raises:
        FileNotFoundError: no such file.
        UnsafePolicyError: loading would unpickle (and not ``allow_pickle``).
        ValueError: not a policy.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no policy file {str(path)!r}")
    if is_benchmarl_policy(path):
        from .benchmarl_policy import BenchMARLPolicy  # weights only: nothing is unpickled

        return BenchMARLPolicy(path)
    if path.is_dir():
        if not (path / "AUV_FORMATION_RLLIB").exists():
            raise ValueError(
                f"{str(path)!r} is a directory, not a policy .zip, an RLlib checkpoint or a "
                "BenchMARL export"
            )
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


def check_policy_spaces(
    model: Any, policy: str, slot_history: int = 0, oracle_slots: bool = False
) -> int:
    """The number of neighbour slots ``K`` of a policy's observation (``OWN + K (SLOT (1 +
    slot_history) + SLOT_ORACLE oracle_slots)`` numbers,
    :func:`~auv_formation_env.env_core.obs_slots`); ``ValueError`` naming both shapes if the
    policy was not trained on this environment."""
    obs = tuple(getattr(getattr(model, "observation_space", None), "shape", None) or ())
    act = tuple(getattr(getattr(model, "action_space", None), "shape", None) or ())
    slots = obs_slots(obs[0], slot_history, oracle_slots) if len(obs) == 1 else None
    if slots is None or act != (3,):
        width = f"{SLOT} K" if not slot_history else f"{SLOT} K x {1 + slot_history}"
        if oracle_slots:
            width += f" + {SLOT_ORACLE} K"
        raise ValueError(
            f"policy {policy!r} was not trained on this environment: it observes shape {obs} "
            f"and acts with shape {act}; the environment observes ({OWN} + {width},) with K >= 1 "
            "neighbour slots and acts with (3,)"
        )
    return slots


def policy_config_path(path: str | Path) -> Path | None:
    """The training ``config.json`` of a learned policy: beside it (``out/model.zip``), one
    level up (``out/checkpoints/*.zip``), or inside an RLlib checkpoint directory; None if
    there is none."""
    path = Path(path)
    if is_benchmarl_policy(path):
        cands: tuple[Path, ...] = (path / "policy.json",)  # its settings travel in it
    elif path.is_dir():
        cands = (path / "config.json",)
    else:
        cands = (path.parent / "config.json", path.parent.parent / "config.json")
    return next((c for c in cands if c.is_file()), None)


def policy_env_settings(path: str | Path, accept_defaults: bool = False) -> dict[str, Any]:
    """The env settings a learned policy acts under (:func:`env_settings`): ``residual_authority``
    (a fraction of each channel's limit), ``control_period`` [s] and its ``reference``, read from
    the ``config.json`` that training saved beside it (:func:`policy_config_path`).

    Raises:
        MissingPolicyConfigError: there is none (a policy copied without it would silently act
            at the defaults), unless ``accept_defaults``: then the training defaults
            (:class:`~baselines.config.TrainConfig`).
    """
    cfg = TrainConfig()
    if is_benchmarl_policy(path):  # its settings travel in its policy.json
        exported = {**OPTIONAL_SETTINGS, **exported_env_settings(path)}
        missing = [k for k in env_settings(cfg) if k not in exported]
        if missing:
            raise ValueError(f"the BenchMARL export's policy.json in {path} lacks {missing}")
        return {k: exported[k] for k in env_settings(cfg)}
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
        cfg = _read_config(cand)
        _check_same_run(Path(path), cfg, cand)
    return env_settings(cfg)


def _read_config(cand: Path) -> TrainConfig:
    """The training config in ``cand``; ``ValueError`` naming the file when it is unreadable."""
    try:
        return TrainConfig.load(cand)
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"cannot read the policy's training config {cand}: {exc}") from exc


def policy_train_config(path: str | Path) -> TrainConfig | None:
    """A learned policy's training config (its ``config.json``, :func:`policy_config_path`);
    None when it has none, or is a BenchMARL export (whose settings travel in its
    ``policy.json``)."""
    cand = policy_config_path(path)
    if cand is None or cand.name != "config.json":
        return None
    return _read_config(cand)


def _check_same_run(path: Path, cfg: TrainConfig, cand: Path) -> None:
    """``ValueError`` when the model ``path`` and the ``config.json`` found for it (``cand``)
    carry different run ids: a model copied into another run's folder would act with that
    run's settings. Models and configs without a run id (older versions) are not compared."""
    if not path.is_file() or cfg.run_id is None:
        return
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


def policy_sizes(path: str | Path) -> list[int] | None:
    """The formation sizes [AUVs] a learned policy was trained on, read from its training
    ``config.json`` (``sizes``; a specialist's is its tier's N); None when they are unknown (a
    BenchMARL export, or a policy without its config)."""
    cfg = policy_train_config(path)
    if cfg is None:
        return None
    return [TIERS[cfg.tier].n_auv] if cfg.tier is not None else list(cfg.sizes)


#: Env settings a policy may lack (exported before they existed): the training defaults.
OPTIONAL_SETTINGS = {
    k: getattr(TrainConfig(), k) for k in ("slot_history", "slot_history_stride", "oracle_slots")
}


def env_settings(cfg: TrainConfig) -> dict[str, Any]:
    """The env settings of a training config: ``residual_authority`` (a fraction of each
    channel's limit), ``control_period`` [s], ``reference`` (a name of
    :data:`baselines.config.REFERENCES`), and the observation's ``slot_history``,
    ``slot_history_stride`` and ``oracle_slots``
    (:class:`~auv_formation_env.env_core.FormationCore`)."""
    return {
        "residual_authority": cfg.residual_authority,
        "control_period": cfg.control_period,
        "reference": cfg.reference,
        "slot_history": cfg.slot_history,
        "slot_history_stride": cfg.slot_history_stride,
        "oracle_slots": cfg.oracle_slots,
    }


# ----------------------------------------------------------------------- training state


def save_vecnormalize(env: Any, path: str | Path) -> Path:
    """The reward-normalisation statistics of a ``VecNormalize`` as JSON (atomically)."""
    from auv_formation_env import atomic

    rms = env.ret_rms
    _check_statistics(rms.mean, rms.var, rms.count, f"the statistics to save to {str(path)!r}")
    doc = {
        "format": "auv-formation-vecnormalize-1",
        "norm_obs": bool(env.norm_obs),
        "norm_reward": bool(env.norm_reward),
        "clip_obs": float(env.clip_obs),
        "clip_reward": float(env.clip_reward),
        "gamma": float(env.gamma),
        "epsilon": float(env.epsilon),
        "ret_rms": {
            "mean": np.asarray(rms.mean).tolist(),
            "var": np.asarray(rms.var).tolist(),
            "count": float(rms.count),
        },
        "returns": np.asarray(env.returns).tolist(),
    }
    return atomic.write_text(path, json.dumps(doc))


def _check_statistics(mean: Any, var: Any, count: Any, what: str) -> None:
    """``ValueError`` unless the return statistics are finite, the variance >= 0 and the count
    > 0 (a NaN variance made torch fail obscurely later; an infinite one was saved as is)."""
    m, v, c = np.asarray(mean, float), np.asarray(var, float), float(count)
    if not (np.isfinite(m).all() and np.isfinite(v).all() and (v >= 0).all()):
        raise ValueError(
            f"{what}: the reward statistics are not finite (mean {m.tolist()}, var {v.tolist()}): "
            "the rewards overflowed; lower the reward weights or the learning rate"
        )
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"{what}: the reward statistics' count must be finite and > 0, got {c}")


def _pickle_allowed(path: Path, what: str, allow_pickle: bool) -> bool:
    """Whether ``path`` is a ``.pkl`` to load with SB3's own (pickling) loader: True only with
    ``allow_pickle``; a ``.pkl`` without it raises :class:`UnsafePolicyError`."""
    if path.suffix != ".pkl":
        return False
    if not allow_pickle:
        raise UnsafePolicyError(
            f"{str(path)!r} is a pickle ({what}); pass --allow-pickle only if you trust it"
        )
    return True


def load_vecnormalize(path: str | Path, venv: Any, allow_pickle: bool = False):
    """A ``VecNormalize`` around ``venv`` with the statistics of ``path``: the JSON of
    :func:`save_vecnormalize`, or (``allow_pickle`` only) SB3's own ``.pkl``."""
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if _pickle_allowed(path, "statistics of an older run", allow_pickle):
        return VecNormalize.load(str(path), venv)
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != "auv-formation-vecnormalize-1":
            raise ValueError("not a statistics file of baselines.train")
        r = doc["ret_rms"]
        _check_statistics(r["mean"], r["var"], r["count"], "the file")
        env = VecNormalize(
            venv,
            norm_obs=doc["norm_obs"],
            norm_reward=doc["norm_reward"],
            clip_obs=doc["clip_obs"],
            clip_reward=doc["clip_reward"],
            gamma=doc["gamma"],
            epsilon=doc["epsilon"],
        )
        env.ret_rms.mean = np.asarray(doc["ret_rms"]["mean"], dtype=np.float64)
        env.ret_rms.var = np.asarray(doc["ret_rms"]["var"], dtype=np.float64)
        env.ret_rms.count = float(doc["ret_rms"]["count"])
        returns = np.asarray(doc["returns"], dtype=np.float64)
        if returns.shape == env.returns.shape:
            env.returns = returns
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"cannot read the normalisation statistics {str(path)!r}: {exc}") from exc
    return env


_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_replay_buffer(model: Any, path: str | Path) -> Path:
    """SAC's replay buffer as ``.npz`` (no pickle; atomically)."""
    from auv_formation_env import atomic

    buf = model.replay_buffer
    arrays = {k: getattr(buf, k) for k in _BUFFER_ARRAYS if getattr(buf, k, None) is not None}
    arrays["meta"] = np.array([buf.pos, int(buf.full), buf.buffer_size, buf.n_envs])
    out = io.BytesIO()
    np.savez(out, **arrays)
    return atomic.write_bytes(path, out.getvalue())


def load_replay_buffer(model: Any, path: str | Path, allow_pickle: bool = False) -> None:
    """Fill ``model.replay_buffer`` from :func:`save_replay_buffer`'s ``.npz`` (or, with
    ``allow_pickle`` only, SB3's own ``.pkl``). A buffer of another size is refused."""
    path = Path(path)
    if _pickle_allowed(path, "a replay buffer of an older run", allow_pickle):
        model.load_replay_buffer(path)
        return
    buf = model.replay_buffer
    try:
        with np.load(path, allow_pickle=False) as z:
            pos, full, size, n_envs = (int(v) for v in z["meta"])
            if (size, n_envs) != (buf.buffer_size, buf.n_envs):
                raise ValueError(
                    f"it holds {size} x {n_envs} transitions; this run's buffer is "
                    f"{buf.buffer_size} x {buf.n_envs}"
                )
            for k in _BUFFER_ARRAYS:
                if k in z.files and getattr(buf, k, None) is not None:
                    arr = z[k]
                    if arr.shape != getattr(buf, k).shape:
                        raise ValueError(f"{k} has shape {arr.shape}")
                    setattr(buf, k, arr.astype(getattr(buf, k).dtype))
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"cannot read the replay buffer {str(path)!r}: {exc}") from exc
    buf.pos, buf.full = pos, bool(full)
