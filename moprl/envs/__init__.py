"""Environments: the domains on MuJoCo and the learned-model env."""

from __future__ import annotations

from moprl.envs.ground_truth import maze_cost, maze_reward, maze_success
from moprl.envs.maze import MazeEnv, MazePhysics, MazeTask, make_dm_env

__all__ = ["MazeEnv", "MazePhysics", "MazeTask", "make_dm_env", "maze_cost", "maze_reward", "maze_success"]
