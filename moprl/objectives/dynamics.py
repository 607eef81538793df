"""The dynamics model's regression loss as a TorchRL ``LossModule``.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.models import DynamicsModel
    >>> from moprl.objectives import DynamicsLoss
    >>> model = DynamicsModel(2, 2, num_cells=16, depth=2)
    >>> batch = TensorDict({keys.OBS: torch.zeros(8, 2), keys.ACTION: torch.zeros(8, 2),
    ...                     keys.NEXT_OBS: torch.ones(8, 2)}, [8])
    >>> DynamicsLoss(model)(batch)["loss_dynamics"].shape
    torch.Size([])
"""

from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from moprl import keys
from moprl.models.dynamics import DynamicsModel
from moprl.models.normalizer import check_features

__all__ = ["DynamicsLoss"]


class DynamicsLoss(LossModule):
    """Mean squared error of the z-scored state change ``Δs = s' - s``.

    Each member's MSE (averaged over rows and features) is summed over the
    ensemble members, so every member gets the gradient it would get alone.
    The targets are z-scored with the model's target normaliser, so fit it
    (:meth:`DynamicsModel.fit_normalizer`) before training.

    Args:
        model: the dynamics model.

    Examples:
        >>> from moprl.models import DynamicsModel
        >>> loss = DynamicsLoss(DynamicsModel(2, 1, num_cells=8, depth=1))
        >>> loss.set_keys(next_obs=("next", "pos"))
        >>> loss.tensor_keys.next_obs
        ('next', 'pos')
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            obs: the observation ``[N, obs_dim]``.
            action: the action ``[N, action_dim]``.
            next_obs: the next observation ``[N, obs_dim]``.
        """

        obs: NestedKey = keys.OBS
        action: NestedKey = keys.ACTION
        next_obs: NestedKey = keys.NEXT_OBS

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_dynamics"]
    _loss_mask_key = None

    def __init__(self, model: DynamicsModel) -> None:
        super().__init__()
        if not isinstance(model, DynamicsModel):
            raise ValueError(f"model must be a DynamicsModel, got {type(model).__name__}")
        self.model = model

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Return ``loss_dynamics`` (scalar) in a new TensorDict."""
        values = {}
        for name in ("obs", "action", "next_obs"):
            key = getattr(self.tensor_keys, name)
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(f"DynamicsLoss needs key {key!r} in the input tensordict")
            values[name] = value
        obs, action, nxt = values["obs"], values["action"], values["next_obs"]
        check_features(nxt, self.tensor_keys.next_obs, self.model.obs_dim)
        pred = self.model.normalized_delta(obs, action)  # [E, ..., D]
        target = self.model.target_normalizer.normalize(nxt - obs)
        per_member = (pred.float() - target.float()).pow(2).flatten(1).mean(-1)
        return TensorDict({"loss_dynamics": per_member.sum()}, batch_size=[])
