site_name: moprl
site_description: Model-based preference-based RL (MoP-RL) as TorchRL components
exclude_docs: |
  api/_*.py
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
  # pages include the examples' own code (--8<-- "docs/examples/x.py:section"); a missing file fails the build
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
      dedent_subsections: true
plugins:
  - search
  # the API reference (docs/api/): griffe reads the sources statically (nothing is imported);
  # tests/test_api_docs.py checks that every name in a subpackage's __all__ has an entry
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/api/_griffe_sphinx_roles.py:SphinxRoles   # :class:`...` roles -> links
            docstring_style: google
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Adding a domain: domains.md
  - Components:
      - Domains: components/domains.md
      - Environments: components/envs.md
      - Learned models: components/models.md
      - Video model (Maze-Image): components/video_model.md
      - Sequence reward (Maze-Image): components/sequence_reward.md
      - Planning: components/planning.md
      - Collectors: components/collectors.md
      - Preferences: components/preferences.md
      - Agents (SAC): components/agents.md
      - Pre-training and D-REX: components/pretrain.md
      - MoP-RL loop: components/algorithms.md
      - Baselines: components/baselines.md
  - Recipes: recipes.md
  - Using a finished run: using_a_run.md
  - A preference loop for any TorchRL algorithm: preference_loop.md
  - Teach it yourself: teach.md
  - One world, many users: worlds.md
  - Distributed collection: distributed.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Agents: api/agents.md
      - Algorithms: api/algorithms.md
      - Baselines: api/baselines.md
      - Collectors: api/collectors.md
      - Domains: api/domains.md
      - Environments: api/envs.md
      - Labeling: api/labeling.md
      - Models: api/models.md
      - Objectives: api/objectives.md
      - Planning: api/planning.md
      - Preferences: api/preferences.md
      - Pre-training: api/pretrain.md
      - Testing helpers: api/testing.md
      - Transforms: api/transforms.md
      - Worlds: api/world.md
  - Results:
      - Maze domain reference: results/maze_reference.md
      - Maze-LowDim Table I: results/maze_lowdim.md
      - "Maze-LowDim: the reward or the refit dynamics?": results/maze_refits.md
      - "Maze-LowDim: the world's draw against the loop's draw": results/maze_loop_draws.md
      - "Maze-LowDim: the evaluation planner on trained runs": results/maze_eval_planner.md
      - "Maze-LowDim: the evaluation planner on the no-bootstrap defaults": results/maze_eval_planner_no_bootstrap.md
      - "Maze-LowDim: the evaluation planner, round four": results/maze_eval_planner_round4.md
      - "Maze-LowDim: the evaluation planner, round five": results/maze_eval_planner_round5.md
      - "Maze-LowDim: offline reward refits": results/maze_reward_refits.md
      - "Maze-LowDim: where the queries were asked": results/maze_query_coverage.md
      - "Maze-LowDim: where the model-start variants asked": results/maze_query_coverage_model_starts.md
      - Maze-LowDim with imperfect labelers: results/maze_labelers.md
      - "Maze-LowDim with imperfect labelers (2026-12-25 morning config)": results/maze_labelers_2026-12-25.md
      - "Maze-LowDim with imperfect labelers (2026-12-24 config)": results/maze_labelers_2026-12-24.md
      - "Maze-LowDim with imperfect labelers (2026-12-23 config)": results/maze_labelers_2026-12-23.md
      - "Maze-LowDim with imperfect labelers (2026-12-17 config)": results/maze_labelers_2026-12-17.md
      - One world, many users: results/many_users.md
      - "One world, many users (2026-12-24 config)": results/many_users_2026-12-24.md
      - "One world, many users (2026-12-17 config)": results/many_users_2026-12-17.md
      - Maze-Image video model quality: results/video_model_quality.md
      - Maze-Image Table II: results/maze_image.md
      - Itch and Hopper: results/itch_hopper.md
      - "Itch and Hopper: held-out seeds": results/itch_heldout.md
      - "Itch and Hopper (2026-12-14 config)": results/itch_hopper_2026-12-14.md
      - Itch along longer runs: results/itch_budget.md
      - "Itch along longer runs: held-out seeds": results/itch_budget_heldout.md
      - "Itch: the task's ceiling": results/itch_ceiling.md
      - "Itch: exploration coverage and the oracle": results/itch_exploration.md
      - Pendulum from preferences (TorchRL SAC): results/pendulum_preferences.md
