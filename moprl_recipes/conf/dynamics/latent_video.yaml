# LatentVideoModel (moprl.models.LatentVideoModel): the video model of frame domains (Maze-Image), an RSSM
# from TorchRL's ObsEncoder / RSSMPrior / RSSMPosterior / ObsDecoder standing in for the paper's SVG-LP
# (docs/components/video_model.md). Fitted on the exploration's frame sequences; the planner plans on its
# prior means in a LatentModelEnv and the real env's frames are filtered into latents (LatentFilter).
# Sizes: PlaNet's are 200 / 30 / 200 with 32 channels; these are smaller, for a 2-core CPU (untuned).
kind: latent_video
frame_size: ${domain.env.image_size}   # the env's frames
channels: 16
belief_dim: 64
state_dim: 16
hidden_dim: 64
min_std: 0.1
free_nats: 3.0
kl_weight: 1.0
foreground_weight: 20.0  # pixels that differ from the median frame weigh 1 + 20 |x - b|: with the plain ELBO (0) the model drew no agent
lr: 1.0e-3
epochs: 20
batch_size: 16
chunk_len: null         # train on windows of this many frames (null: whole episodes)
