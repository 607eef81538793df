"""The PNG plot every recipe writes next to results.json (matplotlib, headless).

The domain's own plots (the maze's rollouts and query pairs, say) are the domain's:
:meth:`moprl.domains.Domain.plot`.
"""

from __future__ import annotations

import os

from matplotlib.figure import Figure

from moprl.domains.base import save_figure


def plot_learning_curve(history: list[dict], path: str | os.PathLike, key: str = "eval/success_rate") -> None:
    """Eval metric against training episodes."""
    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    eps = [h["episode"] for h in history if key in h]
    vals = [h[key] for h in history if key in h]
    ax.plot(eps, vals, marker="o")
    ax.set_xlabel("training rollouts (episodes)")
    ax.set_ylabel(key)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
