# Dynamics data: uniform random actions in the real env.
method: random
num_trajectories: 1000
action_repeat: 1         # hold each uniform draw this many steps (moprl.pretrain.HeldRandomPolicy)
start_seeds: null         # the env seeds of its episodes' starts: null/offset (seed + 1e6 + n, shared with the next seed's, shifted) or independent (docs/recipes.md)
