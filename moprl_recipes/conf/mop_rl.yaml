# MoP-RL (the paper's Algorithm 1). Run: python -m moprl_recipes.mop_rl [overrides]
defaults:
  - exploration: random
  - demos: none
  - dynamics: mlp
  - reward: ensemble
  - planner: icem      # iCEM options, with plain-CEM query candidates at t_keep (planner=cem: the paper's CEM everywhere)
  - query: info_gain
  - labeler: synthetic
  - collector: single
  - logger: wandb
  - _self_
  # last, after this file's own values, so that a domain file (e.g. domain/itch.yaml, package
  # _global_) can set per-domain values of the other groups and of train/eval; command-line
  # overrides still win
  - domain: maze_lowdim
  - override hydra/job_logging: none   # no main.log: a run writes only into its run folder

seed: 0
# where checkpoints, labels, results.json and plots go. null: one folder per config,
# ${runs_root}/mop_rl/<domain>/seed<seed>-<config hash> (with a `latest` link beside it). Rerunning
# the same command resumes there; an explicit run_dir that holds another config is refused
# (only train.num_episodes, eval.*, progress, logger.*, threads and these paths may change)
run_dir: null
runs_root: ${oc.env:MOPRL_RUNS,runs}   # or set MOPRL_RUNS
# exploration data + fitted dynamics, one folder per (seed, domain, exploration, dynamics) config,
# shared by every run with those settings (e.g. the points of a query or reward sweep)
worlds_dir: ${runs_root}/worlds
# use a saved world instead of exploring (a world folder, or a folder name under
# ${worlds_dir}/<domain>/): no exploration, no dynamics fit, 0 exploration env steps; the world's
# exploration and dynamics settings become the run's (docs/worlds.md)
world: null
resume: true
device: cpu
threads: 2          # torch.set_num_threads: 2 for one run on an idle 2-core machine; 1 when runs share the cores

train:
  num_episodes: 18          # training rollouts in the real env
  queries_per_episode: 4    # N (authors: 10; 4 spreads the 60 labels over 15 episodes, see docs/results)
  max_queries: 60           # the total label budget
  m_keep: 10                # candidates kept per CEM iteration at t_keep
  keep_steps: 1             # t_keep steps drawn per episode (the paper: 1; more spreads queries over start states)
  reward_update_every: 1
  explore_before_fit: null  # true: while no label (and no D-REX pair) is held, plan on the RND bonus alone (null/false: the paper, the untrained reward)
  retrain_on_same_labels: false   # true: also refit when no new label arrived (authors' loop)
  rnd_update_every: 1
  rnd_update_steps: 50
  dynamics_update_every: 0  # refit the dynamics on all real transitions every this many episodes (0: never, the paper)
  dynamics_update_until: null  # the last episode after which the dynamics is refit (null: the whole run)
  dynamics_refit_from_scratch: null  # true: each refit starts from fresh weights (null/false: fine-tunes the last fit)
  dynamics_refit_lr: null            # the refits' AdamW learning rate (null: dynamics.lr, the exploration fit's)
  loop_draw: null           # k >= 1: the k-th other draw of the online loop on the same world (t_keep, planner noise, queries, labels, refits, training starts); null: the seed's own
  start_seeds: null         # the env seeds of the training and demo episodes' starts: null/offset (seed + n: the next seed's run starts
                            # where this one's second episode did) or independent (hashed from the seed; docs/recipes.md)
  dynamics_refit_val_horizon: null   # H: refits validate on fixed whole trajectories by the H-step open-loop error, and keep the old weights unless it falls (null: one-step loss, a fresh split per refit)

eval:
  every: 18                 # episodes between evaluations (and after the last); 16 rollouts cost 16 episodes of planning
  episodes: []              # or an explicit list, e.g. [18, 24, 30] (overrides `every`)
  num_rollouts: 16
  seed: 10000
  at_start: false
  rnd_bonus: false          # plan the evaluation rollouts on the reward alone (what the person wants done); true: reward mean + λ·RND, the training objective
  compare_rnd_bonus: false  # also evaluate with the other objective, logged as eval/no_rnd_bonus/* (or eval/rnd_bonus/*)
  planner: null            # planner options for the evaluation planner only, e.g. {horizon: 30, to_episode_end: true}; null: the training planner's

progress: true              # tqdm bars

# hydra writes nothing of its own (no outputs/ or multirun/ folders, no .hydra copies): the run
# folder's config.yaml and results.json are the record
hydra:
  output_subdir: null
  run:
    dir: .
  sweep:
    dir: .
    subdir: .
