"""Residual RL baselines (stable-baselines3) for auv-formation-env.

Needs the ``rl`` extra: ``pip install torch==2.13.0 && pip install -e '.[rl]'``.

- :mod:`baselines.sb3_vec_env`: a native SB3 ``VecEnv`` in which every AUV of every formation is
  one slot (parameter sharing), backed by the batched core (no SuperSuit).
- :mod:`baselines.config`: every training setting, and the one registry of policy names.
- :mod:`baselines.train`: PPO and SAC with TensorBoard, checkpoints, resume, seeds; its run
  directories in :mod:`baselines.rundir`.
- :mod:`baselines.scoring`: any policy through the same env and metrics (``evaluate``); its
  command line is :mod:`baselines.evaluate`, its backends :mod:`baselines.ray_backend`.
- :mod:`baselines.policy_io`: loading policies without unpickling, and their settings.
- :mod:`baselines.stats`: per-episode summaries and bootstrap aggregates.
- :mod:`baselines.benchmark`: the difficulty tiers, RL versus the reference controllers.
"""
