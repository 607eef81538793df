# Model-based D-REX from `num` scripted, deliberately suboptimal demos (Table I "w/ 2 demos").
# The demos are collected in the real env (counted as demo env steps); everything after that
# (behaviour cloning, noisy rollouts, ranking, reward pre-training) happens in the learned model.
num: 2
noise_std: 1.0            # the demonstrator's Gaussian action noise
gain: 5.0                 # its P-gain (the reference controller uses 10)
noise_levels: [0.0, 0.25, 0.5, 0.75]
rollouts_per_level: 10
max_pairs: 600            # a random subset of the ranked pairs (null: all)
in_refit: false           # false: the D-REX pairs only initialise the reward and the online refits
                          # fine-tune on the labels alone (the paper's Algorithm 1); true: every
                          # refit also trains on them (see docs/results/maze_lowdim.md)
