# QuerySelector: BALD over the reward ensemble (authors: 45 candidate pairs, 10 queries).
strategy: info_gain     # info_gain | disagreement | random
pool_size: 45
