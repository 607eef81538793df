"""The maze domain (Maze-LowDim): :class:`MazeLowDim`, its layout :class:`MazeLayout` and its users.

Everything the recipes, plots, benchmarks and the labeling page need to know
about the maze: the real env (:class:`~moprl.envs.MazeEnv` with the domain's
parameters), the layout (arena, walls, goal, start region, and the path of the
ground-truth cost through the walls' openings), the ground truth (the layout's
cost, negated, and the goal-distance success rule), the scripted D-REX
demonstrator (:class:`~moprl.pretrain.ScriptedMazeDemonstrator`), the reference
waypoint controller, what the labeling page draws (the arena, the walls, the
goal and the xy path) and the plots of a run (evaluation rollouts and query
pairs on the maze). It is the worked example of ``docs/domains.md``.

The ground truth is a function of the layout (:meth:`MazeLayout.cost`): the
walls' pass points (:func:`~moprl.envs.ground_truth.maze_gates`) cut the arena into
rooms, and the cost leads from any room to the goal's room through the
openings in between (:func:`~moprl.envs.ground_truth.maze_path_cost`). The
paper's layout is the default, and its cost is the paper's
(:func:`~moprl.envs.ground_truth.maze_cost`) bit for bit.

The goal belongs to the *user*, not to the world (:attr:`MazeLowDim.user_params`):
:data:`MAZE_USERS` holds three synthetic users on the one paper maze, whose
dynamics and specs are the same.

Examples:
    >>> import torch
    >>> from moprl.domains import make_domain
    >>> maze = make_domain("maze_lowdim", stepping="coarse")
    >>> maze.layout.goal, maze.layout.walls[0], maze.layout.waypoints
    ((0.25, -0.25), (-0.1, -0.13, 0.22), ((-0.15, -0.125), (0.15, 0.125)))
    >>> float(maze.reward_fn(torch.tensor([[0.25, -0.25]]))[0])
    -0.0
    >>> user_c = maze.for_user("C")  # the goal in the start room: the same world, another wish
    >>> user_c.layout.goal, user_c.layout.waypoints, user_c.world_params() == maze.world_params()
    ((-0.25, 0.25), (), True)
    >>> page = maze.render_trajectory(torch.tensor([[-0.2, 0.0], [-0.15, -0.05]]))
    >>> page["view"], page["path"][1], page["goal"]
    ('maze', [-0.15000000596046448, -0.05000000074505806], [0.25, -0.25])
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from moprl import keys
from moprl.domains.base import Domain, check_trajectory, register_domain, save_figure
from moprl.envs.ground_truth import (
    MAZE_GOAL,
    MAZE_SUCCESS_DIST,
    maze_gates,
    maze_goal_distance,
    maze_path,
    maze_path_cost,
    maze_room,
    maze_success,
)
from moprl.envs.maze import (
    AGENT_RADIUS,
    ARENA_HALF,
    PAPER_START,
    PAPER_WALLS,
    WALL_HALF_THICKNESS,
    MazeEnv,
    MazeWaypointController,
)

__all__ = ["MAZE_USERS", "MazeLayout", "MazeLowDim", "draw_maze", "plot_eval_trajectories", "plot_query_pairs"]

#: Three synthetic users on the one paper maze, in world coordinates (y up): each one's user parameters.
#: ``A`` wants the paper's goal (bottom right), ``B`` the top right of the same right room, ``C`` the top
#: left of the start room (its path goes through no opening).
MAZE_USERS: dict[str, dict[str, Any]] = {
    "A": {"goal": (0.25, -0.25)},
    "B": {"goal": (0.25, 0.25)},
    "C": {"goal": (-0.25, 0.25)},
}


@dataclasses.dataclass(frozen=True)
class MazeLayout:
    """The maze's world and goal: the arena ``[-arena_half, arena_half]²``, the walls, the goal and the start.

    The path of the ground truth is derived from the walls and the goal: each
    wall's pass point (:attr:`gates`, :func:`~moprl.envs.ground_truth.maze_gates`) is a
    border between two rooms, and from any room the cost leads through the
    gates between it and the goal's room (:meth:`path_from`, :meth:`cost`).

    Attributes:
        arena_half: half the arena's side.
        walls: one ``(x, opening_low, opening_high)`` per interior wall.
        wall_half_thickness: half a wall's thickness.
        goal: the goal position.
        start_region: ``(x_low, x_high, y_low, y_high)`` of the uniform start.
        success_distance: the success rule's bound on the final RMS distance to the goal.
        agent_radius: the agent cylinder's radius.

    Examples:
        >>> import torch
        >>> lay = MazeLayout(goal=(0.25, 0.25))
        >>> lay.gates, lay.path_from((0.2, 0.0))
        (((-0.15, -0.125), (0.15, 0.125)), ((0.25, 0.25),))
        >>> lay.cost(torch.tensor([[0.25, 0.25], [0.2, 0.0]]))
        tensor([0.0000, 0.1275])
        >>> MazeLayout(goal=(-0.25, 0.25)).path_from((0.2, 0.0))  # back through both openings
        ((0.15, 0.125), (-0.15, -0.125), (-0.25, 0.25))
    """

    arena_half: float = ARENA_HALF
    walls: tuple[tuple[float, float, float], ...] = PAPER_WALLS
    wall_half_thickness: float = WALL_HALF_THICKNESS
    goal: tuple[float, float] = MAZE_GOAL
    start_region: tuple[float, float, float, float] = PAPER_START
    success_distance: float = MAZE_SUCCESS_DIST
    agent_radius: float = AGENT_RADIUS

    def __post_init__(self) -> None:
        if len(self.goal) != 2:
            raise ValueError(f"goal must be (x, y), got {self.goal}")
        maze_gates(self.walls)  # refuses two walls at one x

    @classmethod
    def from_params(cls, walls: Sequence[Sequence[float]] = PAPER_WALLS, goal: Sequence[float] = MAZE_GOAL,
                    start_region: Sequence[float] = PAPER_START, agent_radius: float = AGENT_RADIUS,
                    **_: Any) -> MazeLayout:
        """The layout of a :class:`~moprl.envs.MazeEnv` made with these options (the others are ignored)."""
        return cls(walls=tuple(tuple(float(v) for v in w) for w in walls), goal=tuple(float(g) for g in goal),
                   start_region=tuple(float(v) for v in start_region), agent_radius=float(agent_radius))

    # ------------------------------------------------------------------ the path
    @property
    def gates(self) -> tuple[tuple[float, float], ...]:
        """Each wall's pass point, sorted by x (:func:`~moprl.envs.ground_truth.maze_gates`; the paper's for its walls)."""
        return maze_gates(self.walls)

    def room(self, xy: Sequence[float]) -> int:
        """The cost's room of a position: how many gates lie at or left of its x."""
        return maze_room(float(xy[0]), self.gates)

    def path_from(self, xy: Sequence[float]) -> tuple[tuple[float, float], ...]:
        """The points the cost leads through from ``xy``'s room: the gates on the way, then the goal."""
        return maze_path(self.room(xy), self.gates, self.goal)

    @property
    def waypoints(self) -> tuple[tuple[float, float], ...]:
        """The gates on the path from the start region (its centre's room) to the goal, in order."""
        x0, x1, y0, y1 = self.start_region
        return self.path_from(((x0 + x1) / 2, (y0 + y1) / 2))[:-1]

    # ------------------------------------------------------------------ the ground truth
    def cost(self, states: torch.Tensor) -> torch.Tensor:
        """The ground-truth cost of positions ``[..., 2]`` (:func:`~moprl.envs.ground_truth.maze_path_cost`)."""
        return maze_path_cost(states, self.gates, self.goal)

    def reward(self, states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """The ground-truth reward ``-cost(states)`` (the actions are ignored): a domain's ``reward_fn``."""
        return -self.cost(states)

    def success(self, final_states: torch.Tensor) -> torch.Tensor:
        """The paper's rule: the final position's RMS distance to the goal is below :attr:`success_distance`."""
        return maze_success(final_states, self.goal, self.success_distance)


@register_domain
class MazeLowDim(Domain):
    """Maze-LowDim: the paper's 2-D maze, with the position as the state.

    The goal is the user's (:attr:`user_params`): the reward, the success rule, the
    demonstrator and the reference controller follow it, the dynamics and specs do not.
    :meth:`~moprl.domains.Domain.for_user` makes the domain for one of :data:`MAZE_USERS`.

    Args:
        **params: :class:`~moprl.envs.MazeEnv` options (``f_max``, ``stepping``, ``from_pixels``,
            ``horizon``, ``walls``, ``goal``, ``start_region``, ...).
    """

    name = "maze_lowdim"
    env_cls = MazeEnv
    user_params = ("goal",)
    users = MAZE_USERS

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self._layout = MazeLayout.from_params(**params)

    @property
    def layout(self) -> MazeLayout:
        return self._layout

    def world_params(self) -> dict[str, Any]:
        """The parameters minus the goal; with ``from_pixels`` the goal stays in, since the frames draw its marker."""
        params = super().world_params()
        if self.params.get("from_pixels", False) and "goal" in self.params:
            params["goal"] = [float(g) for g in self.params["goal"]]
        return params

    def world_identity(self) -> dict[str, Any]:
        """:meth:`Domain.world_identity <moprl.domains.Domain.world_identity>`; with ``from_pixels``, the goal too."""
        identity = super().world_identity()
        if self.params.get("from_pixels", False):
            identity["params"]["goal"] = list(self.layout.goal)
        return identity

    @property
    def state_key(self) -> str:
        """Where a rollout holds the true position: ``keys.STATE`` beside frames, else the observation."""
        return keys.STATE if self.params.get("from_pixels", False) else keys.OBS

    @property
    def f_max(self) -> float:
        """The action bound (the env's action spec)."""
        return float(self.action_spec().high.max())

    # ------------------------------------------------------------------ ground truth
    @property
    def reward_fn(self):
        """The layout's reward (:meth:`MazeLayout.reward`; for the paper's layout, ``maze_reward``'s values)."""
        return self.layout.reward

    @property
    def success_fn(self):
        return self.success

    def success(self, rollout: TensorDictBase) -> torch.Tensor:
        """The final true position's RMS distance to the goal is below ``layout.success_distance``."""
        return self.layout.success(rollout.get((keys.NEXT, self.state_key))[..., -1, :])

    def rollout_stats(self, rollout: TensorDictBase) -> dict[str, float]:
        """``final_distance`` (mean over the batch of the final position's RMS distance to the goal, the
        success rule's measure), ``final_distance_max`` and ``final_distance_median``: a near miss reads
        apart from a rollout lost behind a wall."""
        final = rollout.get((keys.NEXT, self.state_key))[..., -1, :].reshape(-1, 2)
        d = maze_goal_distance(final, self.layout.goal)
        return {"final_distance": float(d.mean()), "final_distance_median": float(d.median()),
                "final_distance_max": float(d.max())}

    # ------------------------------------------------------------- scripted policies
    def _waypoints(self) -> tuple[tuple[float, float], ...]:
        return (*self.layout.waypoints, self.layout.goal)

    def demonstrator(self, *, noise_std: float, gain: float, generator: torch.Generator | None = None):
        """:class:`~moprl.pretrain.ScriptedMazeDemonstrator` through the layout's waypoints."""
        from moprl.pretrain.demos import ScriptedMazeDemonstrator

        return ScriptedMazeDemonstrator(noise_std=noise_std, gain=gain, f_max=self.f_max,
                                        waypoints=self._waypoints(), generator=generator)

    def reference_policy(self) -> MazeWaypointController:
        """The hand-coded waypoint controller (gain 10; ``benchmarks/maze_reference.py``)."""
        return MazeWaypointController(f_max=self.f_max, waypoints=self._waypoints())

    # ------------------------------------------------------------- people and plots
    def render_trajectory(self, obs: torch.Tensor, actions: torch.Tensor | None = None) -> dict[str, Any]:
        """The arena, the walls, the goal, the start region and the trajectory's xy path.

        Args:
            obs: positions ``[T, 2]``.
            actions: forces ``[T, 2]`` (optional).
        """
        obs = check_trajectory(obs, actions)
        if obs.ndim != 2 or obs.shape[-1] != 2:
            raise ValueError(f"the maze draws positions [T, 2], got {tuple(obs.shape)}")
        lay = self.layout
        return self._page("maze", obs, actions,
                          arena=[-lay.arena_half, lay.arena_half, -lay.arena_half, lay.arena_half],
                          walls=[{"x": x, "opening": [lo, hi], "half_thickness": lay.wall_half_thickness}
                                 for x, lo, hi in lay.walls],
                          goal=list(lay.goal), start_region=list(lay.start_region), agent_radius=lay.agent_radius,
                          path=obs.tolist())

    def plot(self, run_dir: str | os.PathLike, *, eval_rollout: TensorDictBase | None = None,
             pairs: TensorDictBase | None = None) -> list[Path]:
        """``eval_trajectories.png`` (the rollouts on the maze) and ``query_pairs.png`` (the pairs)."""
        written = []
        if eval_rollout is not None:
            written.append(plot_eval_trajectories(eval_rollout, Path(run_dir) / "eval_trajectories.png",
                                                  self.layout, self.state_key))
        if pairs is not None and pairs.batch_size[0] > 0:
            written.append(plot_query_pairs(pairs, Path(run_dir) / "query_pairs.png", self.layout))
        return [p for p in written if p is not None]


# ------------------------------------------------------------------------------ plots (matplotlib, lazily)
def draw_maze(ax: Any, layout: MazeLayout) -> None:
    """Draws the arena, the walls and the goal of ``layout`` on the matplotlib axes ``ax``."""
    from matplotlib.patches import Rectangle

    h, t = layout.arena_half, layout.wall_half_thickness
    ax.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=2, color="k"))
    for x, lo, hi in layout.walls:
        ax.add_patch(Rectangle((x - t, -h), 2 * t, lo + h, color="0.4"))
        ax.add_patch(Rectangle((x - t, hi), 2 * t, h - hi, color="0.4"))
    ax.plot(*layout.goal, marker="*", ms=14, color="gold", mec="k")
    ax.set_xlim(-h - 0.01, h + 0.01)
    ax.set_ylim(-h - 0.01, h + 0.01)
    ax.set_aspect("equal")


def plot_eval_trajectories(rollout: TensorDictBase, path: str | os.PathLike, layout: MazeLayout = MazeLayout(),
                           state_key: str = keys.OBS) -> Path:
    """The rollouts' positions ``[B, T]`` drawn on the maze, saved to ``path``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.5, 4.5))
    ax = fig.subplots()
    draw_maze(ax, layout)
    start = rollout.get(state_key if state_key in rollout.keys() else keys.OBS)
    nxt = rollout.get((keys.NEXT, state_key))
    pos = torch.cat([start[..., :1, :], nxt], dim=-2)
    for traj in pos.reshape(-1, pos.shape[-2], 2):
        ax.plot(traj[:, 0], traj[:, 1], lw=1, alpha=0.8)
        ax.plot(traj[0, 0], traj[0, 1], "k.", ms=4)
    ax.set_title("evaluation rollouts")
    return save_figure(fig, path)


def plot_query_pairs(pairs: TensorDictBase, path: str | os.PathLike, layout: MazeLayout = MazeLayout(),
                     max_pairs: int = 6) -> Path | None:
    """The first ``max_pairs`` pairs on the maze: the preferred trajectory solid, the other dashed."""
    from matplotlib.figure import Figure

    n = min(max_pairs, pairs.batch_size[0])
    if n == 0:
        return None
    fig = Figure(figsize=(3 * n, 3.2))
    axes = fig.subplots(1, n, squeeze=False)
    obs, label, mask = pairs.get(keys.OBS), pairs.get(keys.PREF_LABEL), pairs.get(keys.PREF_MASK)
    for i in range(n):
        ax = axes[0, i]
        draw_maze(ax, layout)
        for j, color in ((0, "tab:blue"), (1, "tab:orange")):
            preferred = (label[i] > 0.5) if j == 0 else (label[i] < 0.5)
            style = "-" if (preferred and mask[i]) else "--"
            ax.plot(obs[i, j, :, 0], obs[i, j, :, 1], style, color=color, lw=1.5)
        status = "skipped" if not mask[i] else ("tie" if label[i] == 0.5 else ("A" if label[i] > 0.5 else "B"))
        ax.set_title(f"pair {i}: {status}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    return save_figure(fig, path)
