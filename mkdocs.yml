site_name: fdigym
site_description: A Gymnasium benchmark for fault detection and isolation in GE-21 turbofan engine control
docs_dir: docs
site_dir: runs/site
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - The environment: environment.md
  - The isolator protocol: protocol.md
  - Suites and metrics: suites.md
  - The entries: entries.md
  - Results: results.md
  - Reading the board: board.md
  - The multi-fault track: multi.md
  - Reproducing the paper: reproduce/reproduce.md
  - Training: training.md
  - RL agents and SB3 models: rl.md
  - Running the board and scaling out: scaling.md
  - Design for contributors: DESIGN.md
  - Contributing: contributing.md
  - Changelog: changelog.md
  - The paper's errata: ERRATA.md
  - API reference:
      - Public API: api/index.md
      - Internals:
          - Core: api/internals/core.md
          - Environment: api/internals/envs.md
          - Fixed isolators: api/internals/baselines.md
          - Learned isolators: api/internals/agents.md
          - Benchmarks: api/internals/benchmarks.md
markdown_extensions:
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [runs/api-src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
not_in_nav: |
  schemas/*
