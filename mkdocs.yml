site_name: moprl
site_description: Model-based preference-based RL (MoP-RL) as TorchRL components
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Adding a domain: domains.md
  - Components:
      - Domains: components/domains.md
      - Environments: components/envs.md
      - Learned models: components/models.md
      - Planning: components/planning.md
      - Collectors: components/collectors.md
      - Preferences: components/preferences.md
      - Agents (SAC): components/agents.md
      - Pre-training and D-REX: components/pretrain.md
      - MoP-RL loop: components/algorithms.md
      - Baselines: components/baselines.md
  - Recipes: recipes.md
  - Teach it yourself: teach.md
  - Distributed collection: distributed.md
  - Benchmarks: benchmarks.md
  - Results:
      - Maze domain reference: results/maze_reference.md
      - Maze-LowDim Table I: results/maze_lowdim.md
      - Itch and Hopper: results/itch_hopper.md
      - Itch along longer runs: results/itch_budget.md
