# RewardEnsemble + Bradley-Terry (authors: 3 x MLP 3 x 512 SELU, state only, lr 2e-4, batch 10).
# The reward ensemble is most of the planning cost; 2 x 256 keeps the main run under 10 minutes.
num_members: 3
num_cells: 256
depth: 2
activation: selu
use_action: false
normalize_inputs: false  # z-score the reward inputs with the exploration data's statistics
lr: 2.0e-4
batch_size: 10
epochs: 50
l2_penalty: 0.0
weight_decay: 0.0
bootstrap: null           # null/true: each member on its own bootstrap resample of the labels; false: every member on every label
label_noise: null         # the chance the fit assumes an answer is random (Christiano et al. 2017: 0.1); null: 0
rnd:
  weight: 0.1            # lambda; 0 disables the bonus
  num_cells: 128
  depth: 2
  out_dim: 64
  lr: 1.0e-4
