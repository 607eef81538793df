"""TorchRL transforms that carry moprl's learned parts into any TorchRL pipeline.

Examples:
    >>> from moprl.models import RewardEnsemble
    >>> from moprl.transforms import LearnedRewardTransform
    >>> LearnedRewardTransform(RewardEnsemble(2, num_cells=8, depth=1)).reward_key
    ('next', 'reward')
"""

from __future__ import annotations

from moprl.transforms.learned_reward import ExplorationBonus, LearnedRewardTransform
from moprl.transforms.run_reward import checkpoint_architecture, load_run_reward, read_run_state
from moprl.transforms.weight_sync import RewardWeightSyncScheme, reward_model_id, reward_weight_sync_schemes

__all__ = [
    "ExplorationBonus",
    "LearnedRewardTransform",
    "RewardWeightSyncScheme",
    "checkpoint_architecture",
    "load_run_reward",
    "read_run_state",
    "reward_model_id",
    "reward_weight_sync_schemes",
]
