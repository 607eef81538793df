# CEMPlanner with iCEM's options (Pinneri et al., CoRL 2020): `planner=icem`. Each option is off in cem.yaml.
# Chosen on tuning seeds 0-2 only: Maze-LowDim closed loop, 16 episodes per seed, the recipe's 2 x 256 dynamics
# learned from random data, the true cost as the reward (benchmarks/planner_speed.py --closed-loop-only); the
# paper-settings table of docs/components/planning.md is written from docs/results/planner_speed.json.
horizon: 20
iterations: 5
population: 50          # first iteration; then max(round(50 / 1.25^i), 2 x elites): 50/40/32/26/20
elites: 5               # 10 % of each iteration's population (at least 2)
warm_start: true        # the previous plan's mean, shifted by one step
min_std: 0.0
momentum: 0.0
init_std: null
dtype: float32
to_episode_end: false
noise_beta: 0.0         # coloured noise hurt on the maze (beta 0.5 no better, 1-2 worse): white noise
keep_elites: 0.3        # elites carried into the next iteration and, shifted, into the next step
population_decay: 1.25
min_population: null    # 2 x elites
return_best: true       # execute the best sequence seen (the mean joins the last iteration)
# the calls at t_keep (the query candidates) are plain CEM calls of the paper's population: a reward learned
# from iCEM's few, carried candidates failed in the loop (0 % at 18 rollouts on tuning seed 0; docs/results)
record_population: 200
record_elites: 20
