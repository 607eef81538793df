# @package _global_
# Hopper backflip (../shared/specs/domains.md; moprl.envs.HopperBackflipEnv), with the authors'
# hyperparameters as the starting point. This file sets values of other groups too (it is
# merged after them); command-line overrides still win.
defaults:
  - override /exploration: rnd_sac
  - _self_

domain:
  name: hopper
  kind: hopper            # read by no code: kept so that runs and worlds made before #27 keep their config hash
  obs_dim: 11               # qpos[1:] (5) + clip(qvel, +-10) (6)
  action_dim: 3
  episode_length: ${.env.horizon}
  env:                      # moprl.envs.HopperBackflipEnv options (the authors' settings)
    horizon: 40
    gravity: -5.0
    frame_skip: 12
    reset_noise: 0.005

exploration:
  num_trajectories: 5000    # the paper's RND-SAC budget

dynamics:                   # authors: lr 5e-4, 100 epochs, batch 32
  lr: 5.0e-4
  epochs: 100
  batch_size: 32

reward:
  use_action: true          # authors: 3 x MLP, state + action
  normalize_inputs: false   # measured: z-scoring lowered the backflip rate (docs/results/itch_hopper.md)
  rnd:
    weight: 0.1

planner:                    # authors: 5 / 200 / 20, horizon = the whole remaining episode (<= 40)
  horizon: 40
  to_episode_end: true      # plans stop at the episode end: the authors' horizon (with the true reward it
  iterations: 5             # beat a fixed horizon on the simulator and on the learned models in an earlier,
  population: 200           # uncommitted measurement; issue #25 reruns the Hopper page)
  elites: 20
  # plain CEM (the recipe's default planner=icem options off): these budgets were measured with it (#25).
  # Written out rather than `override /planner: cem`, which the PEBBLE recipe (no planner group) can't take
  warm_start: false
  noise_beta: 0.0
  keep_elites: 0.0
  population_decay: 1.0
  min_population: null
  return_best: false
  record_population: null
  record_elites: null

query:
  pool_size: 20             # authors: 20 candidate pairs, 5 queries per episode

train:
  num_episodes: 20
  queries_per_episode: 5
  max_queries: 100
  m_keep: 10

eval:
  every: 20
  num_rollouts: 16
