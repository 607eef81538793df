"""moprl's learned models: dynamics, reward ensemble, RND bonus, and the dynamics trainer.

Examples:
    >>> from moprl.models import DynamicsModel, RewardEnsemble, RNDBonus
    >>> RewardEnsemble(2, num_cells=8, depth=1).num_members
    3
"""

from __future__ import annotations

from moprl.models.dynamics import DynamicsModel
from moprl.models.latent import LatentVideoModel, decode_candidates
from moprl.models.normalizer import Normalizer
from moprl.models.reward import RewardEnsemble
from moprl.models.rnd import RNDBonus
from moprl.models.sequence_reward import SequenceRewardEnsemble
from moprl.models.training import DynamicsTrainer

__all__ = ["DynamicsModel", "DynamicsTrainer", "Normalizer", "RNDBonus", "RewardEnsemble"]
__all__ += ["LatentVideoModel", "SequenceRewardEnsemble", "decode_candidates"]
