"""Environments: the domains on MuJoCo and the learned-model env."""

from __future__ import annotations

from moprl.envs.ground_truth import (
    backward_rotations,
    hopper_backflip_reward,
    itch_reward,
    itch_scratching,
    maze_cost,
    maze_reward,
    maze_success,
)
from moprl.envs.hopper import HopperBackflipEnv, HopperBackflipReward, make_hopper_backflip_env
from moprl.envs.itch import ItchReachController, ItchScratchEnv
from moprl.envs.maze import MazeEnv, MazePhysics, MazeTask, make_dm_env

__all__ = [
    "HopperBackflipEnv",
    "HopperBackflipReward",
    "ItchReachController",
    "ItchScratchEnv",
    "MazeEnv",
    "MazePhysics",
    "MazeTask",
    "backward_rotations",
    "hopper_backflip_reward",
    "itch_reward",
    "itch_scratching",
    "make_dm_env",
    "make_hopper_backflip_env",
    "maze_cost",
    "maze_reward",
    "maze_success",
]

