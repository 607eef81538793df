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

import functools
import math
from collections.abc import Sequence

import torch

#: Goal of Maze-LowDim (bottom-right corner of the arena).
MAZE_GOAL = (0.25, -0.25)
#: Waypoints the ground-truth cost passes through (the two wall openings).
MAZE_W1 = (-0.15, -0.125)
MAZE_W2 = (0.15, 0.125)
#: The paper's walls, ``(x, opening_low, opening_high)`` each (``moprl.envs.maze.PAPER_WALLS`` is this).
MAZE_WALLS: tuple[tuple[float, float, float], ...] = ((-0.1, -0.13, 0.22), (0.1, 0.03, 0.28))
#: The paper's pass points, one per wall of :data:`MAZE_WALLS` (sorted by x): where the path to the
#: goal crosses each wall's opening, and the border between the cost's rooms.
MAZE_GATES: tuple[tuple[float, float], ...] = (MAZE_W1, MAZE_W2)
#: Success threshold on the RMS distance of the final state to the goal.
MAZE_SUCCESS_DIST = 0.05


def _check_last_dim(states: torch.Tensor, dim: int, name: str) -> None:
    if states.ndim < 1 or states.shape[-1] != dim:
        raise ValueError(
            f"{name} expects states shaped [..., {dim}], got {tuple(states.shape)}"
        )


def _segment_cost(a: tuple[float, float], b: tuple[float, float]) -> float:
    """The cost's weighted squared distance ``dx^2 + 2 dy^2`` between two points (python floats)."""
    return (a[0] - b[0]) ** 2 + 2 * (a[1] - b[1]) ** 2


def _check_gates(gates: Sequence[Sequence[float]], goal: Sequence[float]) -> tuple[tuple[tuple[float, float], ...],
                                                                                    tuple[float, float]]:
    gates = tuple((float(g[0]), float(g[1])) for g in gates)
    goal_t = tuple(float(v) for v in goal)
    if len(goal_t) != 2:
        raise ValueError(f"goal must be (x, y), got {goal}")
    xs = [g[0] for g in gates]
    if any(b <= a for a, b in zip(xs, xs[1:], strict=False)):
        raise ValueError(f"gates must be sorted by strictly increasing x (one per wall), got {gates}")
    return gates, goal_t


def maze_gates(walls: Sequence[Sequence[float]] = MAZE_WALLS) -> tuple[tuple[float, float], ...]:
    """Each wall's pass point (its *gate*), sorted by x: where the ground-truth cost's path crosses it.

    The paper's walls keep the paper's points (:data:`MAZE_GATES`: 5 cm
    beside each wall, a wall's half thickness plus the agent's radius, and at the heights the
    authors chose). Any other wall's gate is the middle of its opening, on the wall. A gate's x is
    also the border between two rooms of the cost (:func:`maze_path_cost`).

    Args:
        walls: one ``(x, opening_low, opening_high)`` per interior wall, in any order.

    Returns:
        One ``(x, y)`` per wall, sorted by x.

    Raises:
        ValueError: a wall is not ``(x, low, high)``, or two walls stand at the same x.

    Examples:
        >>> maze_gates()
        ((-0.15, -0.125), (0.15, 0.125))
        >>> maze_gates([(0.1, -0.2, 0.0)])
        ((0.1, -0.1),)
    """
    walls = sorted(tuple(float(v) for v in w) for w in walls)
    if any(len(w) != 3 for w in walls):
        raise ValueError(f"each wall must be (x, opening_low, opening_high), got {walls}")
    xs = [w[0] for w in walls]
    if len(set(xs)) != len(xs):
        raise ValueError(f"two walls stand at the same x: {walls}; the cost's rooms need one wall per x")
    if tuple(walls) == tuple(sorted(MAZE_WALLS)):
        return MAZE_GATES
    return tuple((x, (lo + hi) / 2) for x, lo, hi in walls)


def maze_room(x: float, gates: Sequence[Sequence[float]]) -> int:
    """The cost's room of a position's ``x``: how many gates lie at or left of it (0: left of every gate).

    Examples:
        >>> maze_room(-0.2, MAZE_GATES), maze_room(-0.15, MAZE_GATES), maze_room(0.25, MAZE_GATES)
        (0, 1, 2)
    """
    return sum(1 for g in gates if not x < g[0])


def maze_path(room: int, gates: Sequence[Sequence[float]], goal: Sequence[float]) -> tuple[tuple[float, float], ...]:
    """The points the cost leads through from ``room`` to the goal: the gates between the rooms, then the goal.

    Gate ``i`` is the border between rooms ``i`` and ``i + 1``; a room right of the goal's
    goes back through the gates leftwards.

    Examples:
        >>> maze_path(0, MAZE_GATES, MAZE_GOAL)
        ((-0.15, -0.125), (0.15, 0.125), (0.25, -0.25))
        >>> maze_path(2, MAZE_GATES, (-0.25, 0.25))
        ((0.15, 0.125), (-0.15, -0.125), (-0.25, 0.25))
    """
    gates, goal_t = _check_gates(gates, goal)
    target = maze_room(goal_t[0], gates)
    through = gates[room:target] if room <= target else gates[target:room][::-1]
    return (*through, goal_t)


def maze_path_cost(states: torch.Tensor, gates: Sequence[Sequence[float]] = MAZE_GATES,
                   goal: Sequence[float] = MAZE_GOAL) -> torch.Tensor:
    """Per-state ground-truth cost of a maze layout (lower is better), built as the paper's.

    The gates (one pass point per wall, sorted by x) cut the arena into rooms
    (:func:`maze_room`). In a room, the cost is the weighted squared distance
    ``dx^2 + 2 dy^2`` to the next point on the path to the goal
    (:func:`maze_path`: the gate towards the goal's room, or the goal in the
    goal's room) plus the same distance summed over the path's segments from
    that point to the goal. So the cost is 0 at the goal and drops when the
    agent crosses into the next room towards it; the goal may lie in any room.

    With the paper's gates and goal this is :func:`maze_cost`, bit for bit: each
    room's piece is computed with the same operations in the same order
    (``0.215`` is the segment from ``W1`` to ``W2``, ``0.29125`` the one from
    ``W2`` to the goal).

    Args:
        states: positions ``[..., 2]`` (x, y).
        gates: the pass points ``((x, y), ...)``, sorted by increasing x.
        goal: the goal ``(x, y)``.

    Returns:
        The cost per state, shaped ``states.shape[:-1]``.

    Examples:
        >>> import torch
        >>> s = torch.tensor([[-0.2, 0.0], [0.25, 0.25]])
        >>> maze_path_cost(s, MAZE_GATES, (0.25, 0.25))  # user B: the goal at the top right
        tensor([0.2900, 0.0000])
    """
    _check_last_dim(states, 2, "maze_path_cost")
    gates, goal_t = _check_gates(gates, goal)
    x, y = states[..., 0], states[..., 1]
    pieces = []
    for room in range(len(gates) + 1):
        path = maze_path(room, gates, goal_t)
        piece = (x - path[0][0]) ** 2 + 2 * (y - path[0][1]) ** 2
        for a, b in zip(path, path[1:], strict=False):
            piece = piece + _segment_cost(a, b)
        pieces.append(piece)
    cost = pieces[-1]
    for room in range(len(gates) - 1, -1, -1):
        cost = torch.where(x < gates[room][0], pieces[room], cost)
    return cost


@functools.lru_cache(maxsize=64)
def _room_paths(gates: tuple[tuple[float, float], ...], goal: tuple[float, float]
                ) -> tuple[tuple[tuple[float, float], tuple[float, ...]], ...]:
    """Per room: the path's first point and its segments' costs (for :func:`maze_path_cost_xy`)."""
    out = []
    for room in range(len(gates) + 1):
        path = maze_path(room, gates, goal)
        out.append((path[0], tuple(_segment_cost(a, b) for a, b in zip(path, path[1:], strict=False))))
    return tuple(out)


def maze_path_cost_xy(x: float, y: float, gates: Sequence[Sequence[float]] = MAZE_GATES,
                      goal: Sequence[float] = MAZE_GOAL) -> float:
    """:func:`maze_path_cost` of one position, in python floats (the env's per-step reward).

    The same float64 operations in the same order as :func:`maze_path_cost` on a float64
    tensor, so the two agree bit for bit (tested), at a small fraction of the cost of a dozen
    tiny tensor operations per step.

    Examples:
        >>> maze_path_cost_xy(0.25, 0.25, MAZE_GATES, (0.25, 0.25))
        0.0
        >>> maze_path_cost_xy(-0.2, 0.0) == float(maze_path_cost(torch.tensor([-0.2, 0.0], dtype=torch.float64)))
        True
    """
    gates_t, goal_t = _check_gates(gates, goal)
    x, y = float(x), float(y)
    (px, py), segments = _room_paths(gates_t, goal_t)[maze_room(x, gates_t)]
    dx, dy = x - px, y - py
    cost = dx * dx + 2 * (dy * dy)
    for seg in segments:
        cost = cost + seg
    return cost


def maze_cost(states: torch.Tensor) -> torch.Tensor:
    """Per-state ground-truth cost of the paper's maze (lower is better).

    A piecewise quadratic that leads through the opening of the left wall,
    then the opening of the right wall, then to the goal. Each piece is offset
    so that the cost drops when the agent crosses to the next region:
    :func:`maze_path_cost` with the paper's gates and goal.

    Args:
        states: positions ``[..., 2]`` (x, y).

    Returns:
        The cost per state, shaped ``states.shape[:-1]``.
    """
    _check_last_dim(states, 2, "maze_cost")
    return maze_path_cost(states, MAZE_GATES, MAZE_GOAL)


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


# ------------------------------------------------------------------- itch
#: The itch zone's radius: contact within it (and a force below the limit) earns the bonus.
ITCH_RADIUS = 0.025
#: The contact-force limit of the scratch bonus (N).
ITCH_FORCE_LIMIT = 10.0
#: The scratch bonus per step.
ITCH_BONUS = 10.0
#: The action-penalty weight.
ITCH_ACTION_WEIGHT = 0.01


def itch_scratching(states: torch.Tensor) -> torch.Tensor:
    """Whether each step earns the itch task's scratch bonus: ``|d| < 0.025`` and ``0 < f < 10 N``.

    Args:
        states: ``[..., 4]``: ``(d_x, d_y, d_z, f)``.

    Returns:
        A bool tensor shaped ``states.shape[:-1]``.

    Examples:
        >>> import torch
        >>> s = torch.tensor([[0.0, 0.0, 0.01, 4.0], [0.0, 0.0, 0.01, 12.0], [0.0, 0.0, 0.03, 4.0]])
        >>> itch_scratching(s)
        tensor([ True, False, False])
    """
    _check_last_dim(states, 4, "itch_scratching")
    force = states[..., 3]
    return (states[..., :3].norm(dim=-1) < ITCH_RADIUS) & (force > 0) & (force < ITCH_FORCE_LIMIT)


def itch_reward(states: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
    """The itch task's ground-truth reward per step (the authors' reduction of Assistive Gym's).

    ``r = -|d| - 0.01 |a| + 10 * [|d| < 0.025 and 0 < f < 10 N]``, with ``d``
    the tip's offset from the itch and ``f`` the contact force at the itch
    (the state ``(d, f)``), and ``|.|`` the Euclidean norm.

    Args:
        states: ``[..., 4]``: ``(d_x, d_y, d_z, f)``.
        actions: ``[..., 3]`` (required: the reward penalises the action).

    Returns:
        The reward per step, shaped ``states.shape[:-1]``.

    Examples:
        >>> import torch
        >>> s = torch.tensor([[0.0, 0.0, 0.01, 4.0], [0.0, 0.0, 0.1, 0.0]])
        >>> itch_reward(s, torch.zeros(2, 3))
        tensor([ 9.9900, -0.1000])
    """
    _check_last_dim(states, 4, "itch_reward")
    if actions is None:
        raise ValueError("itch_reward needs actions: the reward penalises |a|")
    _check_last_dim(actions, 3, "itch_reward actions")
    if actions.shape[:-1] != states.shape[:-1]:
        raise ValueError(
            f"itch_reward: actions {tuple(actions.shape)} must match states {tuple(states.shape)} but the last dim"
        )
    dist = states[..., :3].norm(dim=-1)
    bonus = itch_scratching(states)
    return -dist - ITCH_ACTION_WEIGHT * actions.to(states.dtype).norm(dim=-1) + ITCH_BONUS * bonus.to(states.dtype)


# ----------------------------------------------------------------- hopper
def hopper_backflip_reward(states: torch.Tensor, actions: torch.Tensor | None) -> torch.Tensor:
    """The Hopper backflip reward (Christiano et al. 2017), per step.

    ``r = backroll * (1 + 0.3 height + 0.1 vel_act + 0.05 backslide)`` with
    ``backroll = -ob[7]`` (torso pitch rate), ``height = ob[0]``,
    ``vel_act = a . ob[8:11]`` and ``backslide = -ob[5]``. The reward pairs
    ``states[..., t, :]`` with ``actions[..., t, :]``: the real env
    (:func:`moprl.envs.make_hopper_backflip_env`) passes the observation
    *before* the action, as the original; on imagined trajectories the
    labeler passes the states as stored.

    Args:
        states: Hopper observations ``[..., 11]``.
        actions: torques ``[..., 3]`` (required).

    Returns:
        The reward per step, shaped ``states.shape[:-1]``.

    Examples:
        >>> import torch
        >>> ob = torch.zeros(11); ob[0] = 1.0; ob[7] = -2.0; ob[8:11] = 1.0
        >>> round(float(hopper_backflip_reward(ob, torch.tensor([1.0, 0.0, 0.0]))), 4)
        2.8
    """
    _check_last_dim(states, 11, "hopper_backflip_reward")
    if actions is None:
        raise ValueError("hopper_backflip_reward needs actions (the vel_act term)")
    _check_last_dim(actions, 3, "hopper_backflip_reward actions")
    backroll = -states[..., 7]
    height = states[..., 0]
    vel_act = (actions.to(states.dtype) * states[..., 8:11]).sum(-1)
    backslide = -states[..., 5]
    return backroll * (1.0 + 0.3 * height + 0.1 * vel_act + 0.05 * backslide)


def backward_rotations(angles: torch.Tensor, unwrap: bool = True) -> torch.Tensor:
    """Full backward rotations of the torso in a pitch-angle trace ``[..., T]``.

    The pitch is integrated step by step (each step's change wrapped into
    ``[-pi, pi)`` when ``unwrap``, so traces wrapped to an interval are read
    correctly as long as a step turns less than half a turn). A backward
    rotation decreases the angle (Hopper's ``rooty`` axis points along -y;
    the backflip reward pays ``-ob[7]``). The count is the largest net
    backward rotation from the start reached during the episode, in whole
    turns: forward rotations never count, and rocking back and forth does not
    add up.

    Args:
        angles: the torso angle ``ob[1]`` over an episode, ``[..., T]`` (include the start).
        unwrap: wrap each step's change into ``[-pi, pi)`` first.

    Returns:
        The number of full backward rotations, ``[...]`` (int64).

    Examples:
        >>> import math, torch
        >>> backward_rotations(torch.linspace(0, -2.5 * 2 * math.pi, 100))
        tensor(2)
        >>> backward_rotations(torch.linspace(0, 3 * 2 * math.pi, 100))
        tensor(0)
    """
    if angles.ndim < 1 or angles.shape[-1] < 1:
        raise ValueError(f"backward_rotations expects angles shaped [..., T], got {tuple(angles.shape)}")
    a = angles.to(torch.float64)
    step = a.diff(dim=-1)
    if unwrap:
        step = torch.remainder(step + math.pi, 2 * math.pi) - math.pi
    back = -torch.cumsum(step, dim=-1)
    if back.shape[-1] == 0:
        return torch.zeros(a.shape[:-1], dtype=torch.long)
    peak = back.max(dim=-1).values.clamp_min(0.0)
    return torch.floor(peak / (2 * math.pi) + 1e-9).to(torch.long)


#: The index of the torso angle in the Hopper observation.
HOPPER_ANGLE_INDEX = 1


def hopper_rotations(start_obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """Backward rotations of Hopper rollouts from ``OBS[..., 0, :]`` and ``NEXT_OBS[..., T, :]``.

    Args:
        start_obs: the observations ``[..., T, 11]`` (only ``[..., 0, :]`` is read).
        next_obs: the next observations ``[..., T, 11]``.

    Returns:
        ``[...]`` rotation counts.
    """
    _check_last_dim(next_obs, 11, "hopper_rotations")
    trace = torch.cat([start_obs[..., :1, HOPPER_ANGLE_INDEX], next_obs[..., HOPPER_ANGLE_INDEX]], dim=-1)
    return backward_rotations(trace)


#: Each family's reward fn(states, actions), kept for existing imports. Nothing in moprl reads it: the
#: labeler, evaluation and benchmarks take a domain object's ``reward_fn`` (:mod:`moprl.domains`).
GROUND_TRUTH_REWARDS = {"maze": maze_reward, "itch": itch_reward, "hopper": hopper_backflip_reward}
