# @package _global_
# Maze-Image (../shared/specs/domains.md; moprl.domains.MazeImage): the paper's maze seen through 64 x 64
# grayscale top-down frames ([1, 64, 64] uint8 under `observation`, the true position under `state` for
# evaluation only). `name` selects the domain object and `env` holds its plain parameters (moprl.envs.MazeEnv
# options); the domain's defaults are the authors' image maze (f_max 0.6, start x ~ U(-0.3, -0.1), goal
# (0.3, -0.3), agent radius 0.025, success at a final RMS distance < 0.03), written out here.
# The synthetic labeler's ground truth (`reward_fn`) is the authors' image rule on the frames shown
# (moprl.preferences.image_labeler). The authors collect exploration data at f_max 0.3
# (MazeImage.exploration_f_max). Scripted image demos: gain 10, noise_std 0.05 reaches the goal 15/16
# (the maze_lowdim demo settings, gain 5 and noise 1.0, 0/16: the corner goal needs a steady hand).
# The domain picks its world and reward (merged after the other groups; command-line overrides still win):
# the video model (dynamics=latent_video) and the LSTM reward over its latents (reward=sequence).
defaults:
  - override /dynamics: latent_video
  - override /reward: sequence
  - _self_

domain:
  name: maze_image
  obs_dim: null           # frames, not a vector: see obs_shape
  obs_shape: [1, "${..env.image_size}", "${..env.image_size}"]   # [1, S, S] uint8
  action_dim: 2
  episode_length: ${.env.horizon}
  env:
    from_pixels: true
    image_size: 64
    f_max: 0.6
    start_region: [-0.3, -0.1, -0.25, 0.25]
    goal: [0.3, -0.3]
    agent_radius: 0.025
    stepping: coarse      # faithful: 500 x 2 ms per step (paper); coarse: 100 x 10 ms, 4.7x faster
    horizon: 30
    physics_version: 2   # 1: the physics of results made before 2026-12-23 (docs/components/envs.md)

# Exploration: uniform random actions, each held for 10 steps: with one draw per step almost no trajectory
# reaches the right room and none comes near the goal, so the video model never sees the agent there
# (docs/results/maze_image.md, "Where random exploration goes"; benchmarks/maze_image_table.py --coverage).
# 1,000 trajectories (30,000 env steps; the paper's budget is 2,000 rollouts).
exploration:
  num_trajectories: 1000
  action_repeat: 10

# The video model's fit: 15 epochs of 1,000 episodes in batches of 16 (945 steps, about 20 minutes on one core)
dynamics:
  epochs: 15
