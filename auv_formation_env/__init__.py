"""auv-formation-env: formation control of underactuated AUVs under acoustic delays.

A batched, compiled simulation of the 5-DOF AUV formation of the source paper (prescribed-
performance formation tracking under time-varying communication delays), its reference
controllers, and RL environments on top.
"""

from __future__ import annotations

__version__ = "0.2.0"

from . import _cache  # noqa: F401, I001 - first: the kernels' cache directory (_cache.py)
from . import scenario, threads  # noqa: F401
from .registration import register_when_imported
from .scenario import Scenario, ScenarioError, load

# the Gymnasium ids, without importing gymnasium here (registered once it is imported)
register_when_imported()


def parallel_env(**kwargs):
    """The PettingZoo ParallelEnv of one formation (see :mod:`.pettingzoo_env`)."""
    from .pettingzoo_env import parallel_env as _parallel_env

    return _parallel_env(**kwargs)


def env(**kwargs):
    """The PettingZoo AEC view of :func:`parallel_env`."""
    from .pettingzoo_env import env as _env

    return _env(**kwargs)


def __getattr__(name: str):
    """``RandomizeSpec`` from the top level, imported on first use (it pulls in the RL layer)."""
    if name == "RandomizeSpec":
        from .env_core import RandomizeSpec

        return RandomizeSpec
    raise AttributeError(f"module 'auv_formation_env' has no attribute {name!r}")


__all__ = [
    "Scenario",
    "ScenarioError",
    "load",
    "scenario",
    "parallel_env",
    "env",
    "RandomizeSpec",
    "__version__",
]
