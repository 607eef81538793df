"""PNG plots the recipes write next to results.json (matplotlib, headless)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from moprl import keys  # noqa: E402
from moprl.envs.ground_truth import MAZE_GOAL  # noqa: E402
from moprl.envs.maze import ARENA_HALF, PAPER_WALLS, WALL_HALF_THICKNESS  # noqa: E402


def _save(fig, path: str | os.PathLike) -> None:
    path = Path(path)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)


def draw_maze(ax, walls=PAPER_WALLS, goal=MAZE_GOAL) -> None:
    """Draws the arena, the walls and the goal on ``ax``."""
    h, t = ARENA_HALF, WALL_HALF_THICKNESS
    ax.add_patch(plt.Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=2, color="k"))
    for x, lo, hi in walls:
        ax.add_patch(plt.Rectangle((x - t, -h), 2 * t, lo + h, color="0.4"))
        ax.add_patch(plt.Rectangle((x - t, hi), 2 * t, h - hi, color="0.4"))
    ax.plot(*goal, marker="*", ms=14, color="gold", mec="k")
    ax.set_xlim(-h - 0.01, h + 0.01)
    ax.set_ylim(-h - 0.01, h + 0.01)
    ax.set_aspect("equal")


def plot_learning_curve(history: list[dict], path: str | os.PathLike, key: str = "eval/success_rate") -> None:
    """Eval metric against training episodes."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    eps = [h["episode"] for h in history if key in h]
    vals = [h[key] for h in history if key in h]
    ax.plot(eps, vals, marker="o")
    ax.set_xlabel("training rollouts (episodes)")
    ax.set_ylabel(key)
    ax.grid(alpha=0.3)
    _save(fig, path)


def plot_eval_trajectories(rollout, path: str | os.PathLike, state_key=keys.OBS) -> None:
    """The eval rollouts' positions drawn on the maze."""
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    draw_maze(ax)
    start = rollout.get(state_key if state_key in rollout.keys() else keys.OBS)
    nxt = rollout.get((keys.NEXT, state_key))
    pos = torch.cat([start[..., :1, :], nxt], dim=-2)
    for traj in pos.reshape(-1, pos.shape[-2], 2):
        ax.plot(traj[:, 0], traj[:, 1], lw=1, alpha=0.8)
        ax.plot(traj[0, 0], traj[0, 1], "k.", ms=4)
    ax.set_title("evaluation rollouts")
    _save(fig, path)


def plot_query_pairs(pairs, path: str | os.PathLike, max_pairs: int = 6) -> None:
    """The last query pairs asked: the preferred trajectory solid, the other dashed."""
    n = min(max_pairs, pairs.batch_size[0])
    if n == 0:
        return
    fig, axes = plt.subplots(1, n, figsize=(3 * n, 3.2), squeeze=False)
    obs = pairs.get(keys.OBS)
    label = pairs.get(keys.PREF_LABEL)
    mask = pairs.get(keys.PREF_MASK)
    for i in range(n):
        ax = axes[0, i]
        draw_maze(ax)
        for j, color in ((0, "tab:blue"), (1, "tab:orange")):
            preferred = (label[i] > 0.5) if j == 0 else (label[i] < 0.5)
            style = "-" if (preferred and mask[i]) else "--"
            ax.plot(obs[i, j, :, 0], obs[i, j, :, 1], style, color=color, lw=1.5)
        status = "skipped" if not mask[i] else ("tie" if label[i] == 0.5 else ("A" if label[i] > 0.5 else "B"))
        ax.set_title(f"pair {i}: {status}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    _save(fig, path)
