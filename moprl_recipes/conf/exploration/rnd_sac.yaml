# Dynamics data from SAC trained on the RND bonus alone (moprl.pretrain.exploration.collect_rnd_sac).
# Authors' explorer: lr 1e-4, batch 64, gamma 0.99, tau 0.003, auto-tuned alpha, intrinsic reward x 20.
# The paper's budgets: 2500 trajectories (itch), 5000 (Hopper); the domain files set them.
method: rnd_sac
num_trajectories: 2500
lr: 1.0e-4
batch_size: 64
gamma: 0.99
tau: 0.003
bonus_scale: 20.0
updates_per_step: 1.0        # SAC updates per env step (about 25 ms each on this 2-core machine)
random_trajectories: 1       # leading episodes of uniform random actions
num_cells: 256               # actor and critics: MLP depth x num_cells, ReLU
depth: 2
rnd_num_cells: 128
rnd_out_dim: 64
rnd_lr: 1.0e-4
rnd_steps_per_trajectory: 20 # RND predictor steps after each trajectory
start_seeds: null         # the env seeds of its episodes' starts: null/offset (seed + 1e6 + n, shared with the next seed's, shifted) or independent (docs/recipes.md)
