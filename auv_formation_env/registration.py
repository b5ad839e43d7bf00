"""Gymnasium ids, registered on import of the package (Gymnasium 1.x has no plugin entry
points, so ``gymnasium.make("auv_formation_env:auv_formation_env/Formation-v0")`` imports the
package first, which runs this; use that module-qualified form wherever the call may run in a
fresh interpreter, e.g. a ``spawn`` or ``forkserver`` vector-env worker).

The ids register no ``max_episode_steps``: the envs end their episodes themselves at
``horizon / control_period`` steps (see :mod:`auv_formation_env.gym_env`), so ``horizon`` and
``control_period`` decide the episode length in ``make``, ``make_vec`` (every vectorization
mode) and direct construction alike. ``make(..., max_episode_steps=N)`` still adds Gymnasium's
``TimeLimit`` of ``N`` steps.

Version history:

- v1: the residual rides on the guarded reference (PPC + RSIOP with
  :class:`~auv_formation_env.controllers.Guards`: pitch envelope, funnel recovery, anti-windup),
  which keeps formations from pitching over where the paper's controller does; the paper's
  exact controller is one argument away (``controller=ControllerConfig()``), and is v0's.
- v0: first release (the paper's PPC + RSIOP as the reference). Later, still v0 (the
  default episode, 300 s = 3000 steps of 0.1 s, is unchanged): the registered
  ``max_episode_steps=3000`` was dropped, since it overrode a longer ``horizon`` and ignored
  ``control_period`` (``gymnasium.spec(id).max_episode_steps`` is now ``None``; the env's own
  ``max_episode_steps`` attribute holds the truncation step); reset infos carry the step infos'
  keys; the vector envs' infos carry ``SyncVectorEnv``'s ``"_key"`` masks and their autoreset
  draws the same seeds as ``SyncVectorEnv``.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

__all__ = ["register_envs", "register_when_imported", "IDS"]

#: The registered ids, newest first (version history in the module docstring).
IDS = (
    "auv_formation_env/Formation-v1",
    "auv_formation_env/FormationSingle-v1",
    "auv_formation_env/Formation-v0",
    "auv_formation_env/FormationSingle-v0",
)


def _version_kwargs(version: str) -> dict:
    from .controllers import ControllerConfig

    # v1: the envs' default (the guarded reference); v0: the paper's controller
    return {} if version == "v1" else {"controller": ControllerConfig()}


def register_envs() -> None:
    """Register the ids (idempotent); imports gymnasium."""
    import gymnasium as gym

    for env_id in IDS:
        name, version = env_id.split("/")[1].split("-")
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=f"auv_formation_env.gym_env:{name}Env",
                vector_entry_point=f"auv_formation_env.gym_env:{name}VectorEnv",
                kwargs=_version_kwargs(version),
            )


class _RegisterOnImport(importlib.abc.MetaPathFinder):
    """Registers the ids as soon as gymnasium has been imported (its module executed), so that
    importing the package (or ``auv_formation_env.dynamics``) does not import gymnasium."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)  # once: the other finders find the real gymnasium
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run = spec.loader.exec_module

        def exec_module(module, run=run):
            run(module)
            register_envs()

        spec.loader.exec_module = exec_module  # this spec's loader only
        return spec


def register_when_imported() -> None:
    """Register the ids now if gymnasium is imported, else right after its import."""
    if "gymnasium" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _RegisterOnImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterOnImport())
