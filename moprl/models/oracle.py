"""A reward "ensemble" of one member that calls a known reward function.

:class:`OracleReward` wraps a ground-truth reward function (for example
:func:`moprl.envs.ground_truth.maze_reward`) behind the output contract of
:class:`~moprl.models.RewardEnsemble`, so planners and model envs can be run
with the true reward. This is for acceptance tests, evaluation and ablations
only: the agent's learning code must never see the ground truth.

Examples:
    >>> import torch
    >>> from moprl.envs.ground_truth import maze_reward
    >>> oracle = OracleReward(maze_reward)
    >>> oracle.members(torch.tensor([[0.25, -0.25]]))
    tensor([[-0.]])
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from moprl import keys

__all__ = ["OracleReward"]


class OracleReward(TensorDictModuleBase):
    """A known reward function ``fn(states, actions) -> [...]`` as a 1-member ensemble.

    The function is evaluated in float32 (also under an autocast), on states
    ``[..., D]`` and, if ``uses_action``, actions ``[..., A]``; otherwise it
    is called with ``actions=None``.

    Args:
        fn: the reward function, vectorised over leading dims.
        uses_action: whether ``fn`` reads the action. If ``True``,
            ``action_dim`` must be given.
        action_dim: the action size (reported as the ``action_dim``
            attribute; ``None`` means state-only, like
            :class:`~moprl.models.RewardEnsemble`).
        obs_key: the state key :meth:`forward` reads.
        action_key: the action key :meth:`forward` reads.
        out_key: where :meth:`forward` writes the mean ``[..., 1]``.
        members_key: where :meth:`forward` writes the members ``[..., 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> oracle = OracleReward(lambda s, a: -(s**2).sum(-1) - (a**2).sum(-1), uses_action=True, action_dim=1)
        >>> td = TensorDict({keys.OBS: torch.ones(3, 2), keys.ACTION: torch.ones(3, 1)}, [3])
        >>> oracle(td)[keys.REWARD_HAT].squeeze(-1)
        tensor([-3., -3., -3.])
    """

    num_members: int = 1

    def __init__(
        self,
        fn: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor],
        uses_action: bool = False,
        action_dim: int | None = None,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.REWARD_HAT,
        members_key: NestedKey = keys.REWARD_MEMBERS,
    ) -> None:
        if not callable(fn):
            raise ValueError("fn must be callable")
        if uses_action and (action_dim is None or action_dim < 1):
            raise ValueError("action_dim must be a positive int when uses_action=True")
        super().__init__()
        self.fn = fn
        self.uses_action = bool(uses_action)
        self.action_dim = action_dim if uses_action else None
        self.in_keys = [obs_key] + ([action_key] if uses_action else [])
        self.out_keys = [out_key, members_key]

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """The reward as a one-member ensemble, ``[..., 1]`` in float32."""
        with torch.autocast(obs.device.type, enabled=False):
            act = action.float() if (self.uses_action and action is not None) else None
            if self.uses_action and act is None:
                raise ValueError(f"OracleReward: {self.in_keys[-1]!r} is required")
            out = self.fn(obs.float(), act)
        if out.shape != obs.shape[:-1]:
            raise ValueError(
                f"OracleReward: fn must return shape {tuple(obs.shape[:-1])}, got {tuple(out.shape)}"
            )
        return out.unsqueeze(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.in_keys[1]) if self.uses_action else None
        members = self.members(tensordict.get(self.in_keys[0]), action)
        tensordict.set(self.out_keys[0], members)
        tensordict.set(self.out_keys[1], members.clone())
        return tensordict
