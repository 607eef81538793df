"""Baselines built on moprl's public API and TorchRL: PEBBLE (SAC + unsupervised pre-training + preferences).

Examples:
    >>> from moprl.baselines import PEBBLE, SACAgent, TanhRewardEnsemble
    >>> TanhRewardEnsemble(2, num_cells=8, depth=1).num_members
    3
"""

from __future__ import annotations

from moprl.baselines.pebble import (
    PEBBLE,
    RunningMeanStd,
    TanhRewardEnsemble,
    knn_state_entropy,
    predict_rewards,
    relabel_rewards,
    sample_segment_pairs,
    select_queries,
)
from moprl.baselines.sac import SACAgent, make_actor, make_qvalue

__all__ = [
    "PEBBLE",
    "RunningMeanStd",
    "SACAgent",
    "TanhRewardEnsemble",
    "knn_state_entropy",
    "make_actor",
    "make_qvalue",
    "predict_rewards",
    "relabel_rewards",
    "sample_segment_pairs",
    "select_queries",
]
