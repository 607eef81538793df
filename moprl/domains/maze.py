"""The maze domain (Maze-LowDim): :class:`MazeLowDim` and its layout, :class:`MazeLayout`.

Everything the recipes, plots, benchmarks and the labeling page need to know
about the maze: the real env (:class:`~moprl.envs.MazeEnv` with the domain's
parameters), the layout (arena, walls, goal, start region and the waypoints of
the ground-truth cost), the ground truth
(:func:`~moprl.envs.ground_truth.maze_reward` and the goal-distance success
rule), the scripted D-REX demonstrator
(:class:`~moprl.pretrain.ScriptedMazeDemonstrator`), the reference waypoint
controller, what the labeling page draws (the arena, the walls, the goal and
the xy path) and the plots of a run (evaluation rollouts and query pairs on
the maze). It is the worked example of ``docs/domains.md``.

The ground-truth cost is the paper's: a fixed function of the position whose
waypoints are the paper's wall openings (``MazeLayout.waypoints``); it does not
follow a changed ``walls`` parameter.

Examples:
    >>> import torch
    >>> from moprl.domains import make_domain
    >>> maze = make_domain("maze_lowdim", stepping="coarse")
    >>> maze.layout.goal, maze.layout.walls[0]
    ((0.25, -0.25), (-0.1, -0.13, 0.22))
    >>> float(maze.reward_fn(torch.tensor([[0.25, -0.25]]))[0])
    -0.0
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
from moprl.envs.ground_truth import MAZE_GOAL, MAZE_SUCCESS_DIST, MAZE_W1, MAZE_W2, maze_reward, maze_success
from moprl.envs.maze import (
    AGENT_RADIUS,
    ARENA_HALF,
    PAPER_START,
    PAPER_WALLS,
    WALL_HALF_THICKNESS,
    MazeEnv,
    MazeWaypointController,
)

__all__ = ["MazeLayout", "MazeLowDim", "draw_maze", "plot_eval_trajectories", "plot_query_pairs"]


@dataclasses.dataclass(frozen=True)
class MazeLayout:
    """The maze's world: the arena ``[-arena_half, arena_half]²``, the walls, the goal and the start region.

    Attributes:
        arena_half: half the arena's side.
        walls: one ``(x, opening_low, opening_high)`` per interior wall.
        wall_half_thickness: half a wall's thickness.
        goal: the goal position.
        start_region: ``(x_low, x_high, y_low, y_high)`` of the uniform start.
        waypoints: the points the ground-truth cost leads through, before the goal (the paper's openings).
        success_distance: the success rule's bound on the final RMS distance to the goal.
        agent_radius: the agent cylinder's radius.
    """

    arena_half: float = ARENA_HALF
    walls: tuple[tuple[float, float, float], ...] = PAPER_WALLS
    wall_half_thickness: float = WALL_HALF_THICKNESS
    goal: tuple[float, float] = MAZE_GOAL
    start_region: tuple[float, float, float, float] = PAPER_START
    waypoints: tuple[tuple[float, float], ...] = (MAZE_W1, MAZE_W2)
    success_distance: float = MAZE_SUCCESS_DIST
    agent_radius: float = AGENT_RADIUS

    @classmethod
    def from_params(cls, walls: Sequence[Sequence[float]] = PAPER_WALLS, goal: Sequence[float] = MAZE_GOAL,
                    start_region: Sequence[float] = PAPER_START, agent_radius: float = AGENT_RADIUS,
                    **_: Any) -> MazeLayout:
        """The layout of a :class:`~moprl.envs.MazeEnv` made with these options (the others are ignored)."""
        return cls(walls=tuple(tuple(float(v) for v in w) for w in walls), goal=tuple(float(g) for g in goal),
                   start_region=tuple(float(v) for v in start_region), agent_radius=float(agent_radius))


@register_domain
class MazeLowDim(Domain):
    """Maze-LowDim: the paper's 2-D maze, with the position as the state.

    Args:
        **params: :class:`~moprl.envs.MazeEnv` options (``f_max``, ``stepping``, ``from_pixels``,
            ``horizon``, ``walls``, ``goal``, ``start_region``, ...).
    """

    name = "maze_lowdim"
    env_cls = MazeEnv

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self._layout = MazeLayout.from_params(**params)

    @property
    def layout(self) -> MazeLayout:
        return self._layout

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
        return maze_reward

    @property
    def success_fn(self):
        return self.success

    def success(self, rollout: TensorDictBase) -> torch.Tensor:
        """The final true position's RMS distance to the goal is below ``layout.success_distance``."""
        final = rollout.get((keys.NEXT, self.state_key))[..., -1, :]
        return maze_success(final, self.layout.goal, self.layout.success_distance)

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
