site_name: auv-formation-env
site_description: >-
  Batched simulation of formations of underactuated 5-DOF AUVs under delayed, lossy acoustic
  links, the paper's PPC + RSIOP controller, PettingZoo/Gymnasium envs and residual-RL baselines.
docs_dir: docs
exclude_docs: |
  hooks.py
strict: true

theme:
  name: material
  features:
    - navigation.tabs
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Home: index.md
  - User guide:
      - Getting started: getting-started.md
      - Environments:
          - "PettingZoo: auv_formation_v1": envs/pettingzoo.md
          - "Gymnasium: Formation-v1": envs/formation.md
          - "Gymnasium: FormationSingle-v1": envs/formation-single.md
          - "TorchRL: FormationTorchEnv (batched)": envs/torchrl.md
          - Threads, processes, toolchains: envs/integration.md
      - Library:
          - The library: library.md
          - Your own controller: controllers.md
          - API reference: api/index.md
          - "One-call runs: runner": api/runner.md
          - "Simulation: core": api/simulation.md
          - "Scenarios: scenario": api/scenario.md
          - "Controllers: controllers": api/controllers.md
          - "Estimators: estimators": api/estimators.md
          - "The RL layer: env_core": api/env-core.md
          - "Envs: factories, vector envs": api/envs.md
      - Scenarios:
          - Scenario files: scenarios.md
          - Faults: faults.md
      - Residual RL and the benchmark:
          - Baselines (train, evaluate, benchmark, Ray): baselines.md
          - Benchmark results (v1): benchmark.md
      - "Speed: how to make it fast": performance.md
      - Reliability and semantics: reliability.md
      - Command line: cli.md
  - The science:
      - The model as implemented: model.md
      - Reproduction of the paper: reproduction.md
  - Development:
      - Contributing: contributing.md
      - Design notes and negative results: dev/design-notes.md
      - "Benchmark v1: designs tried": dev/benchmark-designs.md
      - "Benchmark v0 (history)": dev/benchmark-v0.md
      - Performance history: dev/performance-history.md
      - The kernel's speed: dev/kernel-performance.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            members: false
            heading_level: 1

hooks:
  - docs/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
