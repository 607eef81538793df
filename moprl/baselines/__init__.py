"""Baselines built on moprl's public API and TorchRL: PEBBLE (SAC + unsupervised pre-training + preferences).

``SACAgent``, ``make_actor`` and ``make_qvalue`` live in :mod:`moprl.agents`;
they are re-exported here because :class:`PEBBLE` takes a ``SACAgent``.

Examples:
    >>> from moprl.baselines import PEBBLE, SACAgent, TanhRewardEnsemble
    >>> TanhRewardEnsemble(2, num_cells=8, depth=1).num_members
    3
"""

from __future__ import annotations

from moprl.agents import SACAgent, make_actor, make_qvalue
from moprl.baselines.pebble import PEBBLE
from moprl.baselines.pebble_reward import (
    RunningMeanStd,
    TanhRewardEnsemble,
    knn_state_entropy,
    predict_rewards,
    relabel_rewards,
    sample_segment_pairs,
    select_queries,
)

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
