# BPref's own SAC settings (`sac=bpref`), tuned for 1000-step episodes and ~1e6 updates:
# the default's values with BPref's temperature, discount and target rate.
defaults:
  - default
  - _self_

alpha_lr: 1.0e-4
alpha_init: 0.1
gamma: 0.99
tau: 0.005
