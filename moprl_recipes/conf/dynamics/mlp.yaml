# DynamicsModel: an MLP predicting the state change on z-scored data.
# The authors used 3 x 512 swish (num_cells=512 depth=3); 2 x 256 is 4x cheaper to plan with and
# fits the 2-D maze as well (docs/results/maze_lowdim.md).
num_cells: 256
depth: 2
activation: silu
ensemble_size: 1
propagation: mean
lr: 1.0e-3
weight_decay: 1.0e-4
epochs: 100
batch_size: 256
val_fraction: 0.1
patience: 5
