"""Frames of a trajectory for a video, asked of the domain, and the GIF they make.

:func:`trajectory_frames` asks the domain, never its name:

* a domain with ``render_frames(states, size)`` (Hopper: MuJoCo renders each state, as on the
  labeling page) gives the frames itself;
* any other domain is drawn from its labeling view
  (:meth:`~moprl.domains.Domain.render_trajectory`) with matplotlib: a view with an ``arena``
  and a 2-D ``path`` (the maze: its walls, start region and goal too) as a top-down map with
  the agent moving along the path; any other view (itch, a user's own domain) as its per-step
  series over time with a cursor at the current step.

Examples:
    >>> import torch
    >>> from moprl.domains import make_domain
    >>> frames = trajectory_frames(make_domain("maze_lowdim"), torch.zeros(3, 2), size=64)
    >>> len(frames), frames[0].shape, frames[0].dtype
    (3, (64, 64, 3), dtype('uint8'))
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["pair_frames", "trajectory_frames", "view_frames", "write_gif"]


def trajectory_frames(domain: Any, states: torch.Tensor, size: int = 200,
                      actions: torch.Tensor | None = None) -> list[np.ndarray]:
    """One ``[size, size, 3]`` uint8 frame per state of ``states [T, ...]``, as the domain draws them.

    Args:
        domain: a :class:`~moprl.domains.Domain`.
        states: the states ``[T, *obs_shape]`` (real or imagined).
        size: the frame's side in pixels.
        actions: the actions ``[T, A]`` (optional; passed to the domain's view).

    Returns:
        The frames.
    """
    render = getattr(domain, "render_frames", None)
    if callable(render):
        frames = np.asarray(render(states, size=int(size)), dtype=np.uint8)
        if frames.ndim != 4 or frames.shape[-1] not in (3, 4):
            raise ValueError(f"{type(domain).__name__}.render_frames must return [T, H, W, 3], got {frames.shape}")
        return [f[..., :3] for f in frames]
    return view_frames(domain.render_trajectory(states, actions), size)


def _series(view: dict[str, Any]) -> dict[str, np.ndarray]:
    """The view's per-step numeric entries (one value, or a vector, per step), as ``[T, k]`` arrays."""
    steps = int(view["steps"])
    out = {}
    for name, value in view.items():
        if name in ("steps", "actions") or not isinstance(value, list) or len(value) != steps:
            continue
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if arr.ndim in (1, 2) and np.isfinite(arr).all():
            out[name] = arr.reshape(steps, -1)
    return out


def _canvas(size: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size / 100, size / 100), dpi=100)
    return fig, FigureCanvasAgg(fig)


def _grab(canvas) -> np.ndarray:
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _map_frames(view: dict[str, Any], size: int) -> list[np.ndarray]:
    """A top-down map: the arena, walls, start region and goal (if the view has them), the path so far."""
    from matplotlib.patches import Circle, Rectangle

    fig, canvas = _canvas(size)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9))
    x0, x1, y0, y1 = (float(v) for v in view["arena"])
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, color="k"))
    for wall in view.get("walls", []):
        x, (lo, hi), t = float(wall["x"]), wall["opening"], float(wall.get("half_thickness", 0.01))
        ax.add_patch(Rectangle((x - t, y0), 2 * t, lo - y0, color="0.4"))
        ax.add_patch(Rectangle((x - t, hi), 2 * t, y1 - hi, color="0.4"))
    if "start_region" in view:
        a, b, c, d = (float(v) for v in view["start_region"])
        ax.add_patch(Rectangle((a, c), b - a, d - c, color="tab:green", alpha=0.15, lw=0))
    if "goal" in view:
        ax.plot(*view["goal"][:2], marker="*", ms=max(6, size // 16), color="gold", mec="k")
    path = np.asarray(view["path"], dtype=np.float64)[:, :2]
    ax.plot(*path[0], "k.", ms=4)  # the start
    (line,) = ax.plot([], [], lw=1.5, color="tab:blue")
    agent = Circle(tuple(path[0]), float(view.get("agent_radius", 0.01 * (x1 - x0))), color="tab:red", zorder=3)
    ax.add_patch(agent)
    ax.set_xlim(x0 - 0.01, x1 + 0.01)
    ax.set_ylim(y0 - 0.01, y1 + 0.01)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    title = ax.set_title("", fontsize=8)
    frames = []
    for t in range(len(path)):
        line.set_data(path[: t + 1, 0], path[: t + 1, 1])
        agent.center = tuple(path[t])
        title.set_text(f"step {t}/{len(path) - 1}")
        frames.append(_grab(canvas))
    return frames


def _series_frames(view: dict[str, Any], size: int) -> list[np.ndarray]:
    """The view's per-step series over time, a cursor at the current step (at most 3 panels)."""
    series = dict(list(_series(view).items())[:3])
    steps = int(view["steps"])
    if not series:
        raise ValueError(f"the view {view.get('view')!r} has nothing to draw (no per-step numbers)")
    fig, canvas = _canvas(size)
    axes = fig.subplots(len(series), 1, sharex=True, squeeze=False)[:, 0]
    cursors = []
    for ax, (name, arr) in zip(axes, series.items(), strict=True):
        ax.plot(np.arange(steps), arr, lw=1)
        ax.set_ylabel(name, fontsize=6)
        ax.tick_params(labelsize=5)
        cursors.append(ax.axvline(0, color="tab:red", lw=1))
    title = axes[0].set_title("", fontsize=7)
    frames = []
    for t in range(steps):
        for c in cursors:
            c.set_xdata([t, t])
        title.set_text(f"{view.get('view', '')} step {t}/{steps - 1}")
        frames.append(_grab(canvas))
    return frames


def view_frames(view: dict[str, Any], size: int = 200) -> list[np.ndarray]:
    """Frames of a domain's labeling view (what :meth:`~moprl.domains.Domain.render_trajectory` returns).

    Args:
        view: the view: ``{"view", "steps", ...}``.
        size: the frame's side in pixels.

    Returns:
        ``view["steps"]`` frames ``[size, size, 3]`` uint8.

    Raises:
        ValueError: the view holds nothing to draw.
    """
    if "arena" in view and "path" in view:
        return _map_frames(view, int(size))
    return _series_frames(view, int(size))


def write_gif(path: str | os.PathLike, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    """Writes ``frames`` as a looping GIF at ``fps`` frames a second (imageio, the recipes extra)."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames], duration=1000.0 / fps, loop=0)
    return path


def pair_frames(a: list[np.ndarray], b: list[np.ndarray], gap: int = 8) -> list[np.ndarray]:
    """A query pair as one animation: frame ``t`` of ``a`` and of ``b`` side by side (A left, B right).

    The shorter sequence holds its last frame. Frames are ``[H, W, 3]`` uint8 of one size.

    Examples:
        >>> import numpy as np
        >>> out = pair_frames([np.zeros((4, 4, 3), np.uint8)] * 3, [np.full((4, 4, 3), 255, np.uint8)] * 2, gap=2)
        >>> len(out), out[0].shape, int(out[2][0, -1, 0])
        (3, (4, 10, 3), 255)
    """
    if not a or not b:
        raise ValueError("both sides of the pair need frames")
    if a[0].shape != b[0].shape:
        raise ValueError(f"the two sides' frames differ in shape: {a[0].shape} and {b[0].shape}")
    sep = np.full((a[0].shape[0], int(gap), 3), 255, dtype=np.uint8)
    n = max(len(a), len(b))
    return [np.concatenate([a[min(t, len(a) - 1)], sep, b[min(t, len(b) - 1)]], axis=1) for t in range(n)]
