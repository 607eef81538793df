# PEBBLE baseline (Lee et al. 2021; rll-research/BPref). Run: python -m moprl_recipes.pebble [overrides]
# Shares the domain, labeler and logger groups with mop_rl.yaml: the same task and the same labeler.
defaults:
  # unused by PEBBLE (it explores by state entropy): listed, before the domain, so that a domain
  # file that picks the MoP-RL explorer (domain/itch.yaml: `override /exploration`) composes here too
  - exploration: random
  - domain: maze_lowdim
  - sac: default
  - pebble_reward@reward: default
  - labeler: synthetic
  - logger: wandb
  - _self_
  - override hydra/job_logging: none   # no main.log: a run writes only into its run folder

seed: 0
# null: one folder per config, ${runs_root}/pebble/<domain>/seed<seed>-<config hash>; an explicit
# run_dir that holds another config's run is refused
run_dir: null
runs_root: ${oc.env:MOPRL_RUNS,runs}   # or set MOPRL_RUNS
device: cpu
threads: 2          # torch.set_num_threads
resume: true        # rerunning the same command goes on from the last checkpoint (false: start afresh)
checkpoint_every: 10  # episodes (unsupervised ones included) between checkpoints; one more at the end

unsup:
  num_episodes: 150         # unsupervised rollouts in all (the paper: 150), random ones included
  random_episodes: 10       # uniform random actions first (BPref: 1000 seed steps)
  random_action_repeat: null  # steps each of their random draws is held for (null: 1, one draw per step)
  knn_k: 5                  # k of the k-NN state-entropy estimate

train:
  num_episodes: 200         # training rollouts after pre-training (the paper's 50 / 100 / 200)
  batch_size: 256           # SAC minibatch
  updates_per_step: 2       # gradient steps per env step, in both phases (BPref: 1). 2 took the tuning seeds 0-2 to
                            # 100 % at 50, 100 and 200 rollouts, and the true-reward SAC on seed 0 from 0 % to 100 %
                            # at 100 (docs/results/maze_lowdim.md, 2026-12-24)
  reset_updates: 100        # gradient steps right after the critic reset (BPref: reset_update 100)
  start_seeds: null         # the training episodes' start seeds (docs/recipes.md, "Episode starts"): null/offset (seed + n),
                            # kept here over domain/maze_lowdim.yaml's `independent`, so the frozen PEBBLE rows keep
                            # their config; `independent` hashes them from the seed

# unused by PEBBLE: null here over the domain file's value, so that it stays out of PEBBLE's config hash
exploration:
  start_seeds: null

feedback:
  strategy: disagreement    # disagreement | entropy | uniform (the first session is always uniform)
  segment_len: 15           # BPref: 50 of 1000 steps; half a 30-step maze episode, at random offsets
  queries_per_feed: 10
  feed_every: 20            # training rollouts between sessions: 6 x 10 labels by rollout 100 (BPref-like 5: all by 25)
  max_queries: 60           # the total label budget
  large_batch: 10           # candidate pairs per query kept (BPref)
  pool_episodes: 100        # segments from the last N episodes only (BPref's 100; null: the whole buffer). 100 took the
                            # tuning seeds 0-5 to 100 % at 100 and 200 rollouts (seed 5 from 0 %) (docs/results/maze_lowdim.md, 2026-12-25)

eval:
  episodes: [50, 100, 200]  # training rollouts at which to evaluate (and after the last)
  num_rollouts: 16
  seed: 10000

progress: true              # tqdm bar
plots: true                 # PNG plots in run_dir at the end

# hydra writes nothing of its own (no outputs/ or multirun/ folders, no .hydra copies): the run
# folder's config.yaml and results.json are the record
hydra:
  output_subdir: null
  run:
    dir: .
  sweep:
    dir: .
    subdir: .
