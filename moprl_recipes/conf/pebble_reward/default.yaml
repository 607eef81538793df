# PEBBLE's reward: TanhRewardEnsemble + RewardTrainer (BPref: 3 nets of 3 x 256 LeakyReLU, tanh output,
# Adam lr 3e-4, batch 128, up to 200 epochs per session, stop above 97 % training accuracy).
num_members: 3
num_cells: 256
depth: 3
activation: leaky_relu
use_action: false      # the paper: the maze reward is a function of the state only, for both methods (BPref: (s, a))
lr: 3.0e-4
batch_size: 16         # BPref 128: with 10-60 labels one epoch would be one step
max_epochs: 200
min_epochs: 50         # epochs before the accuracy stop applies (BPref: 0, which stops after 2-3 steps here)
accuracy_stop: 0.97
l2_penalty: 0.0        # weight of the squared-output penalty (BPref: none); keeps the rewards off tanh's flat ends
normalize_inputs: false  # z-score the reward's inputs on the unsupervised data before the first fit (BPref: no)
