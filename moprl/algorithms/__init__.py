"""Algorithms composed from moprl's parts."""

from __future__ import annotations

from moprl.algorithms.checkpoint import CheckpointDir, load_replay_buffer
from moprl.algorithms.evaluation import evaluate_planner, evaluate_policy
from moprl.algorithms.mop_rl import MoPRL

__all__ = ["CheckpointDir", "MoPRL", "evaluate_planner", "evaluate_policy", "load_replay_buffer"]
