"""The hidden ground-truth rewards of each domain.

These functions are for the synthetic labeler and for evaluation only. The
agent's learning code must never call them: the leak test in
``tests/test_leak.py`` replaces the env reward with zeros and checks that
training is unchanged.

All functions are vectorised torch functions of batched states shaped
``[..., T, D]`` (any number of leading dims) and return per-step values
shaped ``[..., T]``.

Examples:
    >>> import torch
    >>> from moprl.envs.ground_truth import maze_cost, maze_success
    >>> s = torch.tensor([[0.25, -0.25]])
    >>> float(maze_cost(s)[0])
    0.0
    >>> bool(maze_success(s))
    True
"""

from __future__ import annotations

import torch

#: Goal of Maze-LowDim (bottom-right corner of the arena).
MAZE_GOAL = (0.25, -0.25)
#: Waypoints the ground-truth cost passes through (the two wall openings).
MAZE_W1 = (-0.15, -0.125)
MAZE_W2 = (0.15, 0.125)
#: Success threshold on the RMS distance of the final state to the goal.
MAZE_SUCCESS_DIST = 0.05


def _check_last_dim(states: torch.Tensor, dim: int, name: str) -> None:
    if states.ndim < 1 or states.shape[-1] != dim:
        raise ValueError(
            f"{name} expects states shaped [..., {dim}], got {tuple(states.shape)}"
        )


def maze_cost(states: torch.Tensor) -> torch.Tensor:
    """Per-state ground-truth cost of the maze (lower is better).

    A piecewise quadratic that leads through the opening of the left wall,
    then the opening of the right wall, then to the goal. Each piece is offset
    so that the cost drops when the agent crosses to the next region.

    Args:
        states: positions ``[..., 2]`` (x, y).

    Returns:
        The cost per state, shaped ``states.shape[:-1]``.
    """
    _check_last_dim(states, 2, "maze_cost")
    x, y = states[..., 0], states[..., 1]
    left = (x - MAZE_W1[0]) ** 2 + 2 * (y - MAZE_W1[1]) ** 2 + 0.215 + 0.29125
    middle = (x - MAZE_W2[0]) ** 2 + 2 * (y - MAZE_W2[1]) ** 2 + 0.29125
    right = (x - MAZE_GOAL[0]) ** 2 + 2 * (y - MAZE_GOAL[1]) ** 2
    return torch.where(x < -0.15, left, torch.where(x < 0.15, middle, right))


def maze_reward(states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
    """The maze's ground-truth reward: the negated :func:`maze_cost`.

    Args:
        states: positions ``[..., 2]``.
        actions: ignored (the maze reward is a function of the state only).

    Returns:
        The reward per state, shaped ``states.shape[:-1]``.
    """
    return -maze_cost(states)


def maze_goal_distance(states: torch.Tensor, goal: tuple[float, float] = MAZE_GOAL) -> torch.Tensor:
    """RMS distance (over the two coordinates) of each state to the goal."""
    _check_last_dim(states, 2, "maze_goal_distance")
    g = torch.as_tensor(goal, dtype=states.dtype, device=states.device)
    return ((states - g) ** 2).mean(-1).sqrt()


def maze_success(
    final_states: torch.Tensor,
    goal: tuple[float, float] = MAZE_GOAL,
    threshold: float = MAZE_SUCCESS_DIST,
) -> torch.Tensor:
    """The maze success rule: the final state's RMS distance to the goal < ``threshold``.

    Args:
        final_states: final positions ``[..., 2]``.
        goal: the goal position.
        threshold: the success distance.

    Returns:
        A boolean tensor shaped ``final_states.shape[:-1]``.
    """
    return maze_goal_distance(final_states, goal) < threshold


#: The registry the labeler and the evaluation use: domain name -> reward fn(states, actions).
GROUND_TRUTH_REWARDS = {"maze": maze_reward}
