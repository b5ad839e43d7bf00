# BenchMARL task auv/paper: the benchmark tier 'paper' (the paper's scenario (Section 5)).
# The tier's scenario, N and per-episode draws are baselines.benchmark.TIERS['paper'].
defaults:
  - auv_task_config
  - _self_

tier: paper
horizon: 300.0  # episode length [s], as the benchmark's standard suite
control_period: 0.1  # [s]
residual_authority: 0.2  # fraction of each channel's limit
reference: guarded  # the controller under the residual: guarded or paper
state: true  # the global state for the centralised critics (MAPPO, MASAC)
reward_abs: 0.0  # [1/m] weight of the absolute true error (the IAE integrand) in the reward
reward_team: 0.0  # share of the formation mean reward in each AUV reward, in [0, 1]
