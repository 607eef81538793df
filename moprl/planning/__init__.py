"""Planners over learned models, and acting from frames through a latent filter.

Examples:
    >>> from moprl.planning import CEMPlanner
    >>> from moprl.testing import make_toy_model_env
    >>> CEMPlanner(make_toy_model_env(), 5, 2, 16, 4).planning_horizon
    5
"""

from __future__ import annotations

from moprl.planning.cem import CEMPlanner
from moprl.planning.latent_filter import FilteredPlanner, LatentFilter

__all__ = ["CEMPlanner", "FilteredPlanner", "LatentFilter"]
