"""Pre-training: exploration data for the dynamics, and reward pre-training from demonstrations."""

from __future__ import annotations

from moprl.pretrain.bc import BCEnsemble, train_bc
from moprl.pretrain.demos import (
    NoisyDemonstrator,
    ScriptedMazeDemonstrator,
    collect_demos,
    load_demos,
    save_demos,
)
from moprl.pretrain.drex import (
    EpsilonGreedy,
    drex_rollouts,
    ground_truth_pair_accuracy,
    pretrain_reward_drex,
    rank_drex_pairs,
)
from moprl.pretrain.exploration import HeldRandomPolicy, collect_random
from moprl.pretrain.warmup import HeldRandomWarmup

__all__ = [
    "BCEnsemble",
    "EpsilonGreedy",
    "HeldRandomPolicy",
    "HeldRandomWarmup",
    "NoisyDemonstrator",
    "ScriptedMazeDemonstrator",
    "collect_demos",
    "collect_random",
    "drex_rollouts",
    "ground_truth_pair_accuracy",
    "load_demos",
    "pretrain_reward_drex",
    "rank_drex_pairs",
    "save_demos",
    "train_bc",
]
