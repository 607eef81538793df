# Dynamics data from CEM planning on the RND bonus inside a learned model (moprl.pretrain.model_exploration):
# uniform random trajectories first, then the explorer's own dynamics model (the `dynamics` group's settings)
# and RND bonus (the `reward.rnd` network settings) are refit every `refit_every` trajectories, and the next
# trajectories are planned towards what the data has not reached. The world's dynamics are then fit on it.
method: model_rnd
num_trajectories: 300
random_trajectories: 50      # leading episodes of uniform random actions
refit_every: 25              # trajectories between refits of the explorer's model and bonus
rnd_steps: 200               # RND predictor steps per refit
rnd_batch_size: 256
# the explorer's planner (CEM, maximising the normalised bonus alone)
horizon: 8
iterations: 5
population: 200
elites: 20
start_seeds: null         # the env seeds of its episodes' starts: null/offset (seed + 1e6 + n, shared with the next seed's, shifted) or independent (docs/recipes.md)
