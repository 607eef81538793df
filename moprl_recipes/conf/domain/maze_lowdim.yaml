# Maze-LowDim (../shared/specs/domains.md). The env options go to moprl.envs.MazeEnv.
name: maze_lowdim
kind: maze
obs_dim: 2
action_dim: 2
episode_length: ${.env.horizon}
env:
  f_max: 2.0
  stepping: coarse      # faithful: 500 x 2 ms per step (paper); coarse: 100 x 10 ms, 4.7x faster
  from_pixels: false
  horizon: 30
