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
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environments:
      - "PettingZoo: auv_formation_v1": envs/pettingzoo.md
      - "Gymnasium: Formation-v1": envs/formation.md
      - "Gymnasium: FormationSingle-v1": envs/formation-single.md
      - "TorchRL: FormationTorchEnv (batched)": envs/torchrl.md
      - Threads, processes, toolchains: envs/integration.md
  - Library and scenarios:
      - The library: library.md
      - Scenario files: scenarios.md
      - Faults: faults.md
  - The model: model.md
  - Reproduction of the paper: reproduction.md
  - Residual RL and the benchmark:
      - Baselines (train, evaluate, benchmark, Ray): baselines.md
      - "Benchmark v1: results": benchmark.md
      - "Benchmark v0 (history)": benchmark-v0.md
  - Performance:
      - Threads, processes, compile, rendering: performance.md
      - The kernel's speed: kernel-performance.md
  - Reliability and semantics: reliability.md
  - Design notes and negative results: design-notes.md
  - Command line: cli.md
  - Contributing: contributing.md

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
