# SequenceRewardEnsemble (moprl.models.SequenceRewardEnsemble): the paper's image reward, an LSTM over the
# observation sequence feeding a per-step reward head, E members, trained with Bradley-Terry. On a video-model
# world (dynamics=latent_video) it reads the video model's latents, so planning never decodes a frame;
# the labeler and the page see the decoded frames. Untuned starting values.
kind: sequence
num_members: 3
hidden_size: 64
num_cells: 64
depth: 1
activation: relu
use_action: false
normalize_inputs: false
lr: 1.0e-3
batch_size: 10
epochs: 50
l2_penalty: 0.0
weight_decay: 0.0
rnd:
  weight: 0.1            # lambda; 0 disables the bonus (on latents)
  num_cells: 128
  depth: 2
  out_dim: 64
  lr: 1.0e-4
