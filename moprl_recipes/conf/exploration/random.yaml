# Dynamics data: uniform random actions in the real env.
method: random
num_trajectories: 1000
