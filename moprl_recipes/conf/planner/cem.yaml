# CEMPlanner (authors: 5 iterations, population 200, 20 elites).
horizon: 20
iterations: 5
population: 200
elites: 20
warm_start: false
min_std: 0.0
momentum: 0.0
init_std: null
dtype: float32          # or bfloat16 (fast only with AMX / AVX512-BF16)
to_episode_end: false   # true: rewards past the episode end don't count (the authors' horizon)
