# QuerySelector: BALD over the reward ensemble (authors: 45 candidate pairs, 10 queries).
strategy: info_gain     # info_gain | disagreement | random
pool_size: 45
# Also plan query candidates inside the learned model from this many seen states per episode (drawn from the
# real transitions: exploration and the run's own episodes), beside the episode's t_keep state. null/0: the
# paper (the episode's states only). model_start_draw: spread (farthest-point, default) | uniform.
# model_start_queries: at most this many of an episode's pairs from the model starts, the rest from the
# episode's own candidates; null: one selection over both (the model starts may take every pair).
# The three keys stay out of the config hash while null (moprl_recipes.run_identity).
model_starts: null
model_start_draw: null
model_start_queries: null
