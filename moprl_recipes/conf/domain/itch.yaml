# @package _global_
# Itch scratching (../shared/specs/domains.md; moprl.envs.ItchScratchEnv), with the authors'
# hyperparameters as the starting point. This file sets values of other groups too (it is
# merged after them); command-line overrides still win, e.g. `exploration=random`.
defaults:
  - override /exploration: rnd_sac
  - _self_

domain:
  name: itch
  kind: itch              # read by no code: kept so that runs and worlds made before #27 keep their config hash
  obs_dim: 4                # tip - itch (3) + contact force at the itch (1)
  action_dim: 3
  episode_length: ${.env.horizon}
  env:                      # moprl.envs.ItchScratchEnv options
    horizon: 200
    step_size: 0.03
    itch_along: 0.1
    itch_around: 60.0
    start_height: [0.1, 0.2]

exploration:
  num_trajectories: 2500    # the paper's RND-SAC budget

dynamics:                   # authors: lr 2e-3, 50 epochs, batch 64
  lr: 2.0e-3
  epochs: 50
  batch_size: 64
  ensemble_size: 5          # ours (#25): 5 members, each imagined step from a member drawn at random
  propagation: random       # (trajectory sampling); with train.keep_steps=4, adopted on tuning seeds 0-7

reward:
  # The authors' reward reads state + action. Ours reads the state only: from the CEM candidates,
  # whose early-iteration action sequences are both large and bad, a state + action reward learned
  # an action penalty ~100x the true 0.01|a| and the planner stopped short of the itch
  # (docs/results/itch_hopper.md). `reward.use_action=true` restores the authors' input.
  use_action: false
  normalize_inputs: true    # z-scored inputs: offsets in cm beside a force in N (ours)
  rnd:
    weight: 0.0             # authors: no RND bonus in planning on this domain

planner:                    # authors: 5 / 200 / 20, horizon = the whole remaining episode
  horizon: 20               # 20 keeps a 200-step episode affordable on CPU
  iterations: 5
  population: 200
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

query:                      # authors: 10 candidate pairs, 10 queries per episode. Ours: 45 pairs, so that
  pool_size: 45             # the information gain picks (measured to help on the tuning seeds; not on a committed page)

train:
  num_episodes: 8           # the paper's table: 8 training rollouts, 80 queries
  queries_per_episode: 10
  max_queries: 80
  m_keep: 10                # authors: 5 (see query.pool_size)
  keep_steps: 4             # ours (#25): candidates kept at 4 steps of each episode (the paper: 1);
                            # docs/results/itch_hopper.md, held out: itch_heldout.md

eval:
  every: 8
  num_rollouts: 8
