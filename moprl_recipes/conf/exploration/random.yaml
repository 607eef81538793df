# Dynamics data: uniform random actions in the real env.
method: random
num_trajectories: 1000
action_repeat: 1         # hold each uniform draw this many steps (moprl.pretrain.HeldRandomPolicy)
