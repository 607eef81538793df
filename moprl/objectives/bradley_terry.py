"""The Bradley-Terry preference loss of a :class:`~moprl.models.RewardEnsemble`.

For a pair of trajectories with per-member returns ``R0_k, R1_k`` the model's
probability that the first is preferred is ``σ(R0_k - R1_k)``. With a soft
label ``y ∈ {0, 0.5, 1}`` (1: first preferred, 0.5: tie) each member's loss is
the cross-entropy ``-[y log σ(R0-R1) + (1-y) log σ(R1-R0)]``, averaged over the
answered pairs (``mask`` True) and summed over members.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.models import RewardEnsemble
    >>> from moprl.objectives import BradleyTerryLoss
    >>> reward = RewardEnsemble(2, num_cells=16, depth=2)
    >>> pairs = TensorDict({keys.OBS: torch.randn(4, 2, 5, 2), keys.PREF_LABEL: torch.tensor([1.0, 0.0, 0.5, 1.0]),
    ...                     keys.PREF_MASK: torch.tensor([True, True, True, False])}, [4])
    >>> out = BradleyTerryLoss(reward, l2_penalty=0.01)(pairs)
    >>> sorted(out.keys())
    ['accuracy', 'loss_bt', 'loss_l2', 'num_pairs']
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from moprl import keys
from moprl.models.reward import RewardEnsemble
from moprl.models.sequence_reward import SequenceRewardEnsemble

__all__ = ["BradleyTerryLoss"]

#: The reward models the loss trains: per-step member rewards ``members(obs, action)`` ``[..., H, E]``.
_REWARD_MODELS = (RewardEnsemble, SequenceRewardEnsemble)


def _obs_shape(reward_model: RewardEnsemble | SequenceRewardEnsemble) -> tuple[int, ...]:
    """The shape of one step's observation: ``(obs_dim,)``, or a sequence reward's ``obs_shape`` (frames)."""
    return tuple(getattr(reward_model, "obs_shape", (reward_model.obs_dim,)))


class BradleyTerryLoss(LossModule):
    """Bradley-Terry cross-entropy with soft labels (ties) and a mask for skipped pairs.

    Input: a TensorDict of pairs with batch ``[B, 2, H]`` holding ``obs``
    ``[B, 2, H, obs_dim]`` (and ``action`` when the reward reads it), ``label``
    ``[B]`` float in ``{0, 0.5, 1}`` and ``mask`` ``[B]`` bool (``False``:
    skipped, left out of the loss). A tensordict cannot hold a ``[B]`` entry
    under a ``[B, 2, H]`` batch, so the pairs tensordict may have batch ``[B]``
    (or ``[B, 2]``, ``[B, 2, H]``); labels and masks may be ``[B]``, ``[B, 1]``,
    or repeated along the pair: ``[B, 2, H]`` / ``[B, 2, H, 1]`` (element
    ``[:, 0, 0]`` is read). The observation fixes the shapes: it must be
    ``[B, 2, H, obs_dim]``.

    With ``per_member_batches=True`` the batch is ``[E, B, 2, H]`` and member
    ``k`` sees only ``td[k]`` (its own bootstrap batch, as
    :class:`~moprl.preferences.trainer.RewardTrainer` uses it).

    Output TensorDict:

    * ``loss_bt``: per-member BT cross-entropy averaged over unmasked pairs,
      summed over members (0 when every pair is masked, never NaN). With ``label_noise=ε``
      each answer is modelled as random with probability ``ε`` (Christiano et al., 2017):
      ``P(first preferred) = ε / 2 + (1 - ε) σ(R_1 - R_2)``, so a few wrong answers cannot
      push the returns apart without bound;
    * ``loss_l2``: ``l2_penalty`` × the mean squared per-step member output
      over unmasked pairs (the authors' output regulariser);
    * ``accuracy`` (detached): the fraction of unmasked, non-tie pairs whose
      preferred trajectory has the higher ensemble-mean return (mean over
      members of per-member accuracy with ``per_member_batches``); NaN when
      there are no such pairs;
    * ``num_pairs`` (detached): the number of unmasked pairs.

    Args:
        reward_model: the reward ensemble: a :class:`~moprl.models.RewardEnsemble`, or a
            :class:`~moprl.models.SequenceRewardEnsemble` (whose observations may be frames
            ``[B, 2, H, C, H', W']``).
        l2_penalty: weight of ``loss_l2`` (>= 0).
        per_member_batches: read a leading member dim (see above).
        label_noise: the modelled chance ``ε`` in ``[0, 1)`` that an answer is random (0: plain
            Bradley-Terry).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.models import RewardEnsemble
        >>> loss = BradleyTerryLoss(RewardEnsemble(1, num_members=2, num_cells=8, depth=1))
        >>> loss.set_keys(label="my_label")
        >>> pairs = TensorDict({keys.OBS: torch.zeros(3, 2, 4, 1), "my_label": torch.ones(3),
        ...                     keys.PREF_MASK: torch.ones(3, dtype=torch.bool)}, [3])
        >>> round(float(loss(pairs)["loss_bt"].detach()), 4)  # equal returns: 2 members x log 2
        1.3863
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            obs: the observations ``[B, 2, H, obs_dim]``.
            action: the actions ``[B, 2, H, action_dim]`` (read when the reward uses them).
            label: the soft label ``[B]``.
            mask: the answered-pair mask ``[B]``.
        """

        obs: NestedKey = keys.OBS
        action: NestedKey = keys.ACTION
        label: NestedKey = keys.PREF_LABEL
        mask: NestedKey = keys.PREF_MASK

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_bt", "loss_l2", "accuracy", "num_pairs"]
    _loss_mask_key = None

    def __init__(
        self,
        reward_model: RewardEnsemble | SequenceRewardEnsemble,
        l2_penalty: float = 0.0,
        per_member_batches: bool = False,
        label_noise: float = 0.0,
    ) -> None:
        super().__init__()
        if not isinstance(reward_model, _REWARD_MODELS):
            raise ValueError(
                f"reward_model must be a RewardEnsemble or SequenceRewardEnsemble, got {type(reward_model).__name__}"
            )
        if not l2_penalty >= 0:
            raise ValueError(f"l2_penalty must be >= 0, got {l2_penalty}")
        if isinstance(label_noise, bool) or not 0.0 <= label_noise < 1.0:
            raise ValueError(f"label_noise must be in [0, 1), got {label_noise!r}")
        self.reward_model = reward_model
        self.l2_penalty = float(l2_penalty)
        self.label_noise = float(label_noise)
        self.per_member_batches = bool(per_member_batches)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _read_pair_vector(
        self, td: TensorDictBase, key: NestedKey, lead_shape: torch.Size, horizon: int, dtype: torch.dtype
    ) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"BradleyTerryLoss needs key {key!r} in the pairs tensordict")
        lead = len(lead_shape)
        shape = tuple(value.shape)
        if shape == (*lead_shape, 1):
            value = value.squeeze(-1)
        elif shape in ((*lead_shape, 2, horizon), (*lead_shape, 2, horizon, 1)):
            value = value[(slice(None),) * lead + (0, 0)]
            if value.ndim > lead:
                value = value.squeeze(-1)
        if tuple(value.shape) != tuple(lead_shape):
            raise ValueError(f"{key!r} must be shaped {list(lead_shape)}, got {shape}")
        if dtype is torch.bool:
            if value.dtype is not torch.bool:
                raise TypeError(f"{key!r} must be a bool tensor, got {value.dtype}")
        elif not value.is_floating_point():
            raise TypeError(f"{key!r} must be a float tensor, got {value.dtype}")
        return value

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute the losses (see the class docstring)."""
        lead = 2 if self.per_member_batches else 1
        num_members = self.reward_model.num_members
        td = tensordict
        obs = td.get(self.tensor_keys.obs, None)
        if obs is None:
            raise KeyError(f"BradleyTerryLoss needs key {self.tensor_keys.obs!r} in the pairs tensordict")
        obs_ndim = len(_obs_shape(self.reward_model))
        step = "obs_dim" if obs_ndim == 1 else "*obs_shape"
        expected = f"[E, B, 2, H, {step}]" if self.per_member_batches else f"[B, 2, H, {step}]"
        if obs.ndim != lead + 2 + obs_ndim or obs.shape[lead] != 2:
            raise ValueError(f"{self.tensor_keys.obs!r} must be shaped {expected}, got {tuple(obs.shape)}")
        if self.per_member_batches and obs.shape[0] != num_members:
            raise ValueError(
                f"per_member_batches expects {self.tensor_keys.obs!r} with a leading dim of {num_members} members, "
                f"got {tuple(obs.shape)}"
            )
        lead_shape, horizon = obs.shape[:lead], obs.shape[lead + 1]
        action = td.get(self.tensor_keys.action, None) if self.reward_model.uses_action else None
        if self.reward_model.uses_action and action is None:
            raise KeyError(f"BradleyTerryLoss needs key {self.tensor_keys.action!r} in the pairs tensordict")
        label = self._read_pair_vector(td, self.tensor_keys.label, lead_shape, horizon, torch.float32)
        mask = self._read_pair_vector(td, self.tensor_keys.mask, lead_shape, horizon, torch.bool)
        bad = mask & ~((label == 0) | (label == 0.5) | (label == 1))
        if bad.any():
            raise ValueError(
                f"{self.tensor_keys.label!r} must be in {{0, 0.5, 1}} on answered pairs; {int(bad.sum())} are not"
            )

        if self.per_member_batches:
            step_r = self.reward_model.members_each(obs, action)  # [E, B, 2, H]
            returns = step_r.sum(-1)  # [E, B, 2]
            logits = (returns[..., 0] - returns[..., 1]).float()  # [E, B]
        else:
            step_r = self.reward_model.members(obs, action)  # [B, 2, H, E]
            returns = step_r.sum(-2)  # [B, 2, E]
            logits = (returns[:, 0] - returns[:, 1]).float().movedim(-1, 0)  # [E, B]
            label = label.unsqueeze(0).expand_as(logits)
            mask = mask.unsqueeze(0).expand_as(logits)
        # skipped pairs may carry any label (even NaN): neutralise it so no NaN reaches the gradient
        label = torch.where(mask, label.to(logits.dtype), torch.full_like(logits, 0.5))
        if self.label_noise > 0:  # log P(first) and log P(second) under the random-answer mixture
            floor = math.log(self.label_noise / 2)
            keep = math.log1p(-self.label_noise)
            log_first = torch.logaddexp(torch.full_like(logits, floor), keep + F.logsigmoid(logits))
            log_second = torch.logaddexp(torch.full_like(logits, floor), keep + F.logsigmoid(-logits))
            ce = -(label * log_first + (1 - label) * log_second)
        else:
            ce = F.binary_cross_entropy_with_logits(logits, label, reduction="none")
        ce = torch.where(mask, ce, torch.zeros_like(ce))
        count = mask.sum(-1).clamp_min(1)  # [E]
        loss_bt = (ce.sum(-1) / count).sum()

        if self.l2_penalty > 0:
            sq = step_r.float().pow(2)
            if self.per_member_batches:
                sq = sq.mean((-1, -2))  # [E, B]
            else:
                sq = sq.mean((1, 2)).movedim(-1, 0)  # [E, B]
            sq = torch.where(mask, sq, torch.zeros_like(sq))
            loss_l2 = self.l2_penalty * (sq.sum(-1) / count).sum()
        else:
            loss_l2 = logits.new_zeros(())

        with torch.no_grad():
            decided = mask & (label != 0.5)
            if self.per_member_batches:
                correct = ((logits > 0) == (label > 0.5)) & decided
                per_member = correct.sum(-1).float() / decided.sum(-1).float()
                accuracy = per_member.mean()
            else:
                mean_logit = logits.mean(0)
                d0 = decided[0]
                correct = ((mean_logit > 0) == (label[0] > 0.5)) & d0
                accuracy = correct.sum().float() / d0.sum().float()
            num_pairs = mask[0].sum() if not self.per_member_batches else mask.sum().float() / num_members

        return TensorDict(
            {
                "loss_bt": loss_bt,
                "loss_l2": loss_l2,
                "accuracy": accuracy.detach(),
                "num_pairs": torch.as_tensor(num_pairs, dtype=torch.float32).detach(),
            },
            batch_size=[],
        )
