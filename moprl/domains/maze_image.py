"""The image maze domain (Maze-Image): :class:`MazeImage`, the paper's second headline domain.

The agent sees only 64 × 64 grayscale top-down frames of the maze
(``MazeEnv(from_pixels=True)``: ``[1, 64, 64]`` uint8 under ``keys.OBS``), and
the true position goes under ``keys.STATE`` beside each frame, for the success
rule, the scripted demonstrator and the plots only. The authors' image maze
(``../shared/specs/domains.md``) differs from Maze-LowDim in its parameters,
which are this domain's defaults (:data:`MAZE_IMAGE_PARAMS`): ``f_max`` 0.6
(0.3 while collecting exploration data: :attr:`MazeImage.exploration_f_max`),
the start ``x ~ U(-0.3, -0.1)`` (``y ~ U(-0.25, 0.25)`` as in Maze-LowDim; the
facts give only x), the goal ``(0.3, -0.3)`` in the corner, a smaller agent
(radius 0.025) and success when the final RMS distance to the goal is below
0.03 (:data:`MAZE_IMAGE_SUCCESS_DIST`; the agent's centre can come within
0.025 of the corner in each axis, an RMS distance of 0.025). The walls are the
paper's.

The ground truth that labels pairs reads frames, not states: :attr:`MazeImage.reward_fn`
is the authors' image rule (:class:`~moprl.preferences.image_labeler.ImageMazeScore`:
the agent found in each frame from the pixels, scored by its position), so a
:class:`~moprl.preferences.labelers.SyntheticLabeler` of ``reward_fn`` is the
:class:`~moprl.preferences.image_labeler.ImageMazeLabeler` and judges a model's
predicted frames as a person looking at them would. :meth:`MazeImage.state_reward`
is the same rule on true positions (for checks), and the env's own
``("next", "reward")`` stays the layout's path cost, as in Maze-LowDim.

What a person sees on the labeling page is the frames themselves
(:meth:`MazeImage.render_frames`: each frame scaled up with nearest-neighbour
pixels, so the page shows exactly what the model predicted), animated side by
side (the page's ``"frames"`` view).

Measured for #24 (coarse stepping, 16 episodes from the starts of ``make_env(seed=123)``): the reference controller (gain 10)
reaches the goal 16/16; the demonstrator 13/16 with gain 5 and no noise, 9/16
with gain 5 and noise std 0.05, 15/16 with gain 10 and noise std 0.05, 4/16
with gain 5 and noise std 0.1, 1/16 with noise std 0.3, and 0/16 with the
Maze-LowDim demo settings (gain 5, noise std 1.0): the corner goal leaves about
7 mm of slack. Aiming at the goal itself, ``(0.3, -0.3)``, the reference
controller reaches it only 4/16 (the corner's contacts throw the agent back),
hence the reachable corner as its last waypoint. On 200 random pairs of
10-step random-action trajectories from random starts, the image labeler on
the frames agreed with the same rule on the true positions on 200/200 and with
the env's path cost on 90 % (seed 100; ``tests/test_maze_image.py`` holds a smaller version).

Examples:
    >>> import torch
    >>> from moprl.domains import make_domain
    >>> maze = make_domain("maze_image", stepping="coarse")
    >>> tuple(maze.observation_spec().shape), maze.observation_spec().dtype, maze.f_max
    ((1, 64, 64), torch.uint8, 0.6)
    >>> maze.layout.goal, maze.layout.success_distance, maze.layout.agent_radius
    ((0.3, -0.3), 0.03, 0.025)
    >>> env = maze.make_env(seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape, td["next", "state"].shape
    (torch.Size([3, 1, 64, 64]), torch.Size([3, 2]))
    >>> maze.reward_fn(td["next", "observation"]).shape  # the image rule reads the frames alone
    torch.Size([3])
    >>> page = maze.render_trajectory(td["next", "observation"])
    >>> page["view"], page["steps"], maze.render_frames(td["next", "observation"], size=128).shape
    ('frames', 3, (3, 128, 128, 3))
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from moprl import keys
from moprl.domains.base import check_trajectory, register_domain, save_figure
from moprl.domains.maze import MazeLowDim
from moprl.envs.maze import MazeWaypointController
from moprl.preferences.image_labeler import ImageMazeRule, ImageMazeScore, TopCamera

__all__ = ["MAZE_IMAGE_PARAMS", "MAZE_IMAGE_SUCCESS_DIST", "MazeImage", "frame_strip", "plot_frame_strips"]

#: The authors' image maze, as ``MazeEnv`` options: the domain's defaults (any can be overridden).
MAZE_IMAGE_PARAMS: dict[str, Any] = {
    "from_pixels": True,
    "image_size": 64,
    "f_max": 0.6,
    "start_region": (-0.3, -0.1, -0.25, 0.25),
    "goal": (0.3, -0.3),
    "agent_radius": 0.025,
    "horizon": 30,
}
#: The success rule's bound on the final RMS distance to the goal (the authors' image maze).
MAZE_IMAGE_SUCCESS_DIST = 0.03


@register_domain
class MazeImage(MazeLowDim):
    """Maze-Image: the paper's maze seen through 64 × 64 grayscale frames, with the authors' image-maze parameters.

    It is :class:`~moprl.domains.maze.MazeLowDim` with pixels: the layout, the success rule (on the true
    position under ``keys.STATE``), the demonstrator and the reference controller (both on the true
    state) come from there; the labeler's ground truth, the page's view and the plots read frames.

    Args:
        **params: :class:`~moprl.envs.MazeEnv` options over :data:`MAZE_IMAGE_PARAMS` (``stepping``,
            ``f_max``, ``horizon``, ...); ``from_pixels`` must stay ``True``.
        waypoint: the image rule's point before the right wall (default ``(0.12, 0.12)``).
        bonus: the image rule's bonus past the right wall (default 1.0).
        missing: the image rule's score of a frame without a visible agent (``"worst"`` or ``"hold"``).

    Attributes:
        exploration_f_max: the authors' action bound while collecting exploration data (0.3).
    """

    name = "maze_image"
    users = {}
    exploration_f_max: float = 0.3

    def __init__(self, waypoint: tuple[float, float] = (0.12, 0.12), bonus: float = 1.0,
                 missing: str = "worst", **params: Any) -> None:
        params = {**MAZE_IMAGE_PARAMS, **params}
        if params["from_pixels"] is not True:
            raise ValueError("maze_image observes frames: from_pixels must be True (use maze_lowdim for positions)")
        super().__init__(**params)
        self._layout = dataclasses.replace(self._layout, success_distance=MAZE_IMAGE_SUCCESS_DIST)
        self.rule = ImageMazeRule(waypoint=tuple(float(v) for v in waypoint), goal=self._layout.goal,
                                  wall_x=max(w[0] for w in self._layout.walls), bonus=float(bonus),
                                  arena_half=self._layout.arena_half)
        self.score = ImageMazeScore(self.rule, missing=missing,
                                    camera=TopCamera(self._layout.arena_half, int(params["image_size"])))

    @property
    def f_max(self) -> float:
        """The action bound (the ``f_max`` parameter; no env is made)."""
        return float(self.params["f_max"])

    # ------------------------------------------------------------------ ground truth
    @property
    def reward_fn(self) -> ImageMazeScore:
        """The authors' image rule on frames ``[..., T, 1, S, S] -> [..., T]`` (the labeler's ground truth)."""
        return self.score

    def state_reward(self, states: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """The image rule on true positions ``[..., T, 2]``: what :attr:`reward_fn` reads off perfect frames."""
        return self.rule(states)

    # ------------------------------------------------------------- scripted policies
    def _waypoints(self) -> tuple[tuple[float, float], ...]:
        """The layout's gates, then the goal clipped to where the agent's centre can be (``arena_half - radius``).

        The authors' goal lies in the arena's corner, which the agent's centre cannot reach; a controller
        that keeps pushing into the corner is thrown back by the contacts (measured: 4 of 16 reference
        episodes end at the goal aiming at ``(0.3, -0.3)``, 16 of 16 aiming at ``(0.275, -0.275)``).
        """
        lay = self.layout
        reach = lay.arena_half - lay.agent_radius
        goal = tuple(min(max(g, -reach), reach) for g in lay.goal)
        return (*lay.waypoints, goal)

    def demonstrator(self, *, noise_std: float, gain: float, generator: torch.Generator | None = None):
        """:class:`~moprl.pretrain.ScriptedMazeDemonstrator` on the true state (``keys.STATE``), for image demos."""
        from moprl.pretrain.demos import ScriptedMazeDemonstrator

        return ScriptedMazeDemonstrator(noise_std=noise_std, gain=gain, f_max=self.f_max,
                                        waypoints=self._waypoints(), generator=generator, obs_key=keys.STATE)

    def reference_policy(self) -> MazeWaypointController:
        """The waypoint controller (gain 10) on the true state (``keys.STATE``)."""
        return MazeWaypointController(f_max=self.f_max, waypoints=self._waypoints(), obs_key=keys.STATE)

    # ------------------------------------------------------------- people and plots
    def _frames(self, obs: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        obs = check_trajectory(obs, actions)
        size = int(self.params["image_size"])
        if tuple(obs.shape[1:]) != (1, size, size):
            raise ValueError(f"maze_image shows frames [T, 1, {size}, {size}], got {tuple(obs.shape)}")
        return obs[:, 0]

    def render_trajectory(self, obs: torch.Tensor, actions: torch.Tensor | None = None) -> dict[str, Any]:
        """The page's ``"frames"`` view: the frames themselves come from :meth:`render_frames` (a PNG strip).

        Args:
            obs: frames ``[T, 1, S, S]`` (real or predicted).
            actions: forces ``[T, 2]`` (optional).
        """
        frames = self._frames(obs, actions)
        return self._page("frames", frames, actions, image_size=int(frames.shape[-1]),
                          caption="frames of the maze seen from above (as the model predicted them); "
                                  "the white disc is the agent, the dark grey dot in the corner the goal")

    def render_frames(self, states: torch.Tensor, size: int = 160) -> np.ndarray:
        """Frames ``[T, 1, S, S]`` as RGB ``[T, size, size, 3]`` uint8, scaled with nearest-neighbour pixels.

        Values are clamped to ``[0, 255]`` (a predicted frame may lie outside).
        """
        return frame_strip(self._frames(states), size, join=False)

    def plot(self, run_dir: str | os.PathLike, *, eval_rollout: TensorDictBase | None = None,
             pairs: TensorDictBase | None = None) -> list[Path]:
        """``eval_trajectories.png`` (true positions on the maze), ``eval_frames.png`` (each rollout's frames as
        a strip) and ``query_pairs.png`` (each pair's two frame strips)."""
        written = super().plot(run_dir, eval_rollout=eval_rollout, pairs=None)
        if eval_rollout is not None:
            frames = eval_rollout.get((keys.NEXT, keys.OBS))
            rows = [(f"rollout {i}", f) for i, f in enumerate(frames.reshape(-1, *frames.shape[-4:])[:6])]
            written.append(plot_frame_strips(rows, Path(run_dir) / "eval_frames.png"))
        if pairs is not None and pairs.batch_size[0] > 0:
            obs, label, mask = pairs.get(keys.OBS), pairs.get(keys.PREF_LABEL), pairs.get(keys.PREF_MASK)
            rows = []
            for i in range(min(4, obs.shape[0])):
                status = "skipped" if not mask[i] else ("tie" if label[i] == 0.5 else ("A" if label[i] > 0.5 else "B"))
                rows += [(f"pair {i} A ({status})", obs[i, 0]), (f"pair {i} B", obs[i, 1])]
            written.append(plot_frame_strips(rows, Path(run_dir) / "query_pairs.png"))
        return written

    @torch.no_grad()
    def record_episode(self, make_env: Callable[..., EnvBase], policy: Callable[[TensorDictBase], TensorDictBase],
                       episode_length: int, seed: int, tries: int = 3, size: int = 200) -> dict[str, Any]:
        """The first of ``tries`` successful episodes (else the one ending nearest the goal), as its frames.

        Returns:
            ``{"frames", "success", "final_distance", "eval_seed_offset"}``: the env's own frames, scaled up.
        """
        best = None
        goal = torch.tensor(self.layout.goal)
        for i in range(tries):
            env = make_env(seed=int(seed) + i)
            try:
                td = env.rollout(episode_length, policy, break_when_any_done=False)
            finally:
                env.close()
            frames = torch.cat([td.get(keys.OBS)[:1], td.get((keys.NEXT, keys.OBS))], 0)
            final = td.get((keys.NEXT, keys.STATE))[-1]
            dist = float(((final - goal) ** 2).mean().sqrt())
            shot = {"frames": list(self.render_frames(frames, size)), "success": bool(dist < self.layout.success_distance),
                    "final_distance": round(dist, 4), "eval_seed_offset": i}
            if best is None or (shot["success"], -dist) > (best["success"], -best["final_distance"]):
                best = shot
            if shot["success"]:
                break
        return best


# ------------------------------------------------------------------------------ frames and plots
def frame_strip(frames: torch.Tensor, size: int, join: bool = True) -> np.ndarray:
    """Grayscale frames ``[T, S, S]`` (or ``[T, 1, S, S]``) scaled to ``size`` pixels as RGB uint8.

    Args:
        frames: the frames (0-255, any dtype; clamped).
        size: each frame's side in the result.
        join: one strip ``[size, T * size, 3]`` (frame ``t`` at ``x = t * size``), else ``[T, size, size, 3]``.

    Examples:
        >>> import torch
        >>> frame_strip(torch.zeros(3, 64, 64), 32).shape, frame_strip(torch.zeros(3, 1, 8, 8), 16, join=False).shape
        ((32, 96, 3), (3, 16, 16, 3))
    """
    if frames.ndim == 4 and frames.shape[1] == 1:
        frames = frames[:, 0]
    if frames.ndim != 3:
        raise ValueError(f"frames must be shaped [T, S, S] or [T, 1, S, S], got {tuple(frames.shape)}")
    src = frames.detach().float().clamp(0, 255)
    idx = (torch.arange(int(size)) * src.shape[-1]) // int(size)  # nearest neighbour: the pixels stay visible
    grey = src[:, idx][:, :, idx].round().to(torch.uint8).numpy()
    rgb = np.repeat(grey[..., None], 3, axis=-1)
    return np.concatenate(list(rgb), axis=1) if join else rgb


def plot_frame_strips(rows: list[tuple[str, torch.Tensor]], path: str | os.PathLike, max_frames: int = 10) -> Path:
    """One labelled row of frames per ``(title, frames [T, 1, S, S])``, at most ``max_frames`` evenly spaced
    frames each, saved to ``path``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1.2 * max_frames, 1.35 * max(1, len(rows))))
    axes = fig.subplots(max(1, len(rows)), 1, squeeze=False)
    for ax, (title, frames) in zip(axes[:, 0], rows, strict=False):
        t = frames.shape[0]
        pick = sorted({round(k * (t - 1) / max(1, max_frames - 1)) for k in range(min(t, max_frames))})
        ax.imshow(frame_strip(frames[pick], 64), interpolation="nearest")
        ax.set_title(f"{title}: frames {pick[0]}..{pick[-1]} of {t}", fontsize=8, loc="left")
        ax.set_xticks([])
        ax.set_yticks([])
    return save_figure(fig, path)
