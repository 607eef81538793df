# SyntheticLabeler: the domain's ground truth on the imagined states.
kind: synthetic
mode: skip              # skip (the paper) | tie (the authors' code)
threshold: 0.0
beta: .inf              # Boltzmann rationality; .inf = perfect
eps_mistake: 0.0
gamma: 1.0              # myopic discount
