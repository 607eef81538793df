# BPref's SAC settings as they are (`sac=bpref`), tuned for 1000-step episodes and ~1e6 updates.
# SACAgent (TorchRL SACLoss + TD(0) + SoftUpdate). BPref: gamma 0.99, alpha_init 0.1 (learned, target -|A|),
# tau 0.005, lr 1e-4 (3e-4 for actor/critic in its Meta-world scripts), 2 x 1024 MLPs (3 x 256 Meta-world).
# Smaller nets here: the maze state is 2-D and the CPU budget is tight.
num_cells: 256
depth: 2
activation: relu
actor_lr: 3.0e-4
critic_lr: 3.0e-4
alpha_lr: 1.0e-4
alpha_init: 0.1
gamma: 0.99
tau: 0.005
