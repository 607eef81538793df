"""Tiny envs, models and fixtures that tests and doc examples share.

Examples:
    >>> from moprl.testing import make_toy_model_env
    >>> make_toy_model_env().obs_dim
    2
"""

from __future__ import annotations

from moprl.testing.toy import NormBonus, PointMassDynamics, QuadraticReward, make_toy_model_env

__all__ = ["NormBonus", "PointMassDynamics", "QuadraticReward", "make_toy_model_env"]
