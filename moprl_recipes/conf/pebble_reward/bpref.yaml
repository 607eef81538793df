# BPref's own reward training (`pebble_reward@reward=bpref`): batch 128 and the 97 % accuracy stop
# from the first epoch on.
defaults:
  - default
  - _self_

batch_size: 128
min_epochs: 0
