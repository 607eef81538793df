# @package _global_
# Maze-LowDim (../shared/specs/domains.md): `name` selects the domain object (moprl.domains.MazeLowDim), and
# `env` holds its plain parameters, the options of moprl.envs.MazeEnv. obs_dim, action_dim and episode_length
# size the models and buffers; the recipe checks them against the domain (docs/components/envs.md).
# This file sets values of other groups too (it is merged after them, as domain/itch.yaml does); command-line
# overrides still win.
domain:
  name: maze_lowdim
  kind: maze                # read by no code: kept so that runs and worlds made before #27 keep their config hash
  obs_dim: 2
  action_dim: 2
  episode_length: ${.env.horizon}
  # A synthetic user (moprl.domains.maze.MAZE_USERS: A, the paper's goal; B, the top right; C, the start room's
  # top left) is `+domain.user=B` on the command line. The key is absent here on purpose: a key in this file,
  # even `user: null`, would change the config hash of every existing run. The goal is the user's (the reward
  # and the success rule), not the world's: the same dynamics serve every user.
  env:
    f_max: 2.0
    stepping: coarse      # faithful: 500 x 2 ms per step (paper); coarse: 100 x 10 ms, 4.7x faster
    from_pixels: false
    horizon: 30
    physics_version: 2   # 1: the physics of results made before 2026-12-23 (docs/components/envs.md)

# Real env steps (#23): 140 random trajectories, each uniform draw held for 10 steps so the same steps travel
# further (4,200 env steps instead of 30,000), the dynamics refit on all real transitions after every training
# episode, and 6 queries per episode (the 60 labels by episode 10). Chosen on tuning seeds 0-2
# (docs/results/maze_lowdim.md, the Lever rows); frozen for the held-out seeds on 2026-12-23.
# The refits stop after episode 10, when the labels are in: the tuning row "Lever: dynamics refits stop when the
# labels are in (episode 10)" against the 2026-12-23 defaults; frozen for the held-out seeds on 2026-12-24.
# Every run's episodes start from env seeds hashed from its seed (`start_seeds: independent`), so the seeds of a
# split are independent draws of their starts (before, consecutive seeds shared all but one, shifted by one
# episode): by the rule of benchmarks/plans/maze_independent_starts_2026-12-25.md on tuning seeds 17-28 (11 of 12
# at 100 %, as with the old starts; docs/results/maze_loop_draws.md); frozen for the held-out seeds on 2026-12-25.
exploration:
  num_trajectories: 140
  action_repeat: 10
  start_seeds: independent
# Every reward member fits every label (no bootstrap resamples): the tuning setting "reward members on every
# label (no bootstrap)" of docs/results/maze_loop_draws.md against the 2026-12-24 defaults rerun on the same 16
# tuning (seed, loop draw) pairs, by the rule of benchmarks/plans/maze_reward_bootstrap_2026-12-25.md; frozen for
# the held-out seeds on 2026-12-25.
reward:
  bootstrap: false
# With demos (demos=scripted), every online refit also trains on the ranked D-REX pairs: the tuning row "Lever: 2
# demos, reward members on every label, D-REX pairs in every refit" against its baseline on tuning seeds 0-5
# (docs/results/maze_lowdim.md), by the rule of benchmarks/plans/maze_demos_in_refit_2026-12-25.md. Without demos the
# key does nothing and stays out of the config hash (moprl_recipes.run_identity).
demos:
  in_refit: true
train:
  start_seeds: independent
  dynamics_update_every: 1
  dynamics_update_until: 10
  queries_per_episode: 6
