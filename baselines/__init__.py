"""Residual RL baselines (stable-baselines3) for auv-formation-env.

Needs the ``rl`` extra: ``pip install torch==2.13.0 && pip install -e '.[rl]'``.

- :mod:`baselines.sb3_vec_env`: a native SB3 ``VecEnv`` in which every AUV of every formation is
  one slot (parameter sharing), backed by the batched core (no SuperSuit).
- :mod:`baselines.train`: PPO and SAC with TensorBoard, checkpoints, resume, seeds.
- :mod:`baselines.evaluate`: any policy through the same env and metrics.
- :mod:`baselines.benchmark`: the difficulty tiers, RL versus the reference controllers.
"""
