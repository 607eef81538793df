# SACAgent (TorchRL SACLoss + TD(0) + SoftUpdate). BPref: gamma 0.99, alpha_init 0.1 (learned, target -|A|),
# tau 0.005, lr 1e-4 (3e-4 for actor/critic in its Meta-world scripts), 2 x 1024 MLPs (3 x 256 Meta-world).
# Smaller nets here: the maze state is 2-D and the CPU budget is tight.
num_cells: 256
depth: 2
activation: relu
actor_lr: 3.0e-4
critic_lr: 3.0e-4
# Scaled to 30-step episodes and ~10k updates (docs/components/baselines.md); BPref's values: `sac=bpref`.
alpha_lr: 1.0e-3        # BPref 1e-4: alpha only fell 0.1 -> 0.038 within the budget
alpha_init: 0.02        # BPref 0.1
gamma: 0.95             # BPref 0.99: a 20-step horizon; the goal is ~8 steps away
tau: 0.01               # BPref 0.005
target_update_every: 1  # BPref 2: the target critics move on every second gradient step
# the actor's std: TorchRL's NormalParamExtractor mapping (std 1 at a zero output). BPref squashes the
# log-std into [-5, 2] by tanh (std 0.22 at a zero output, >= e^-5): about biased_softplus_0.22_0.0067
scale_mapping: biased_softplus_1.0
scale_lb: 1.0e-4
weight_init: default    # default (PyTorch's) | orthogonal (BPref: orthogonal weights, zero biases)
