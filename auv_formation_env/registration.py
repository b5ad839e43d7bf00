"""Gymnasium ids, registered on import of the package (Gymnasium 1.x has no plugin entry
points, so ``gymnasium.make("auv_formation_env:auv_formation_env/Formation-v0")`` imports the
package first, which runs this)."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["register_envs", "IDS"]

#: Version history: v0 (first release).
IDS = ("auv_formation_env/Formation-v0", "auv_formation_env/FormationSingle-v0")

#: 300 s at the default 0.1 s control period.
MAX_EPISODE_STEPS = 3000


def register_envs() -> None:
    """Register the ids (idempotent)."""
    for env_id, cls in zip(IDS, ("Formation", "FormationSingle"), strict=True):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=f"auv_formation_env.gym_env:{cls}Env",
                vector_entry_point=f"auv_formation_env.gym_env:{cls}VectorEnv",
                max_episode_steps=MAX_EPISODE_STEPS,
            )
