# BenchMARL's config.yaml (benchmarl/conf/config.yaml) with the auv tasks of this directory:
#   python -m baselines.benchmarl_tasks algorithm=mappo task=auv/paper
# BenchMARL's own algorithm, experiment and model configs are found through the search path.
defaults:
  - experiment: base_experiment
  - algorithm: ???
  - task: ???
  - model: layers/mlp
  - model@critic_model: layers/mlp
  - _self_

hydra:
  searchpath:
    - pkg://benchmarl.conf

seed: 0
# where the trained actor is exported (baselines.benchmarl_policy); null: <experiment folder>/policy
export: null
