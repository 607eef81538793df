"""Tiny deterministic stand-ins for the learned models, for tests and doc examples.

They follow the same tensor contracts as the real models
(:class:`~moprl.models.DynamicsModel`, :class:`~moprl.models.RewardEnsemble`,
:class:`~moprl.models.RNDBonus`) so that :class:`~moprl.envs.model_env.LearnedModelEnv`
and :class:`~moprl.planning.CEMPlanner` can be tested in milliseconds and
against hand-computed values.

Examples:
    >>> import torch
    >>> from moprl.testing import PointMassDynamics, QuadraticReward
    >>> nxt, std = PointMassDynamics(dt=0.5).predict(torch.zeros(1, 2), torch.ones(1, 2))
    >>> nxt
    tensor([[0.5000, 0.5000]])
    >>> QuadraticReward(goal=(1.0, 1.0)).members(nxt)
    tensor([[-0.5000]])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded

from moprl import keys

__all__ = ["PointMassDynamics", "QuadraticReward", "NormBonus", "make_toy_model_env"]


class PointMassDynamics(TensorDictModuleBase):
    """A linear point mass: ``s' = s + dt * a`` (in the first ``action_dim`` coordinates).

    Args:
        obs_dim: the state size.
        action_dim: the action size (``<= obs_dim``).
        dt: the step gain.
        obs_key: the state key.
        action_key: the action key.
        out_key: where :meth:`forward` writes the next state.
        std_key: where :meth:`forward` writes the (zero) uncertainty.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> td = TensorDict({keys.OBS: torch.zeros(2), keys.ACTION: torch.ones(2)}, [])
        >>> PointMassDynamics(dt=0.1)(td)[keys.NEXT_OBS]
        tensor([0.1000, 0.1000])
    """

    def __init__(
        self,
        obs_dim: int = 2,
        action_dim: int = 2,
        dt: float = 0.1,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.NEXT_OBS,
        std_key: NestedKey = keys.DYN_STD,
    ) -> None:
        if obs_dim < 1:
            raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
        if not 1 <= action_dim <= obs_dim:
            raise ValueError(f"action_dim must be in [1, obs_dim], got {action_dim}")
        super().__init__()
        self.in_keys = [obs_key, action_key]
        self.out_keys = [out_key, std_key]
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        gain = torch.zeros(action_dim, obs_dim)
        gain[:, :action_dim] = dt * torch.eye(action_dim)
        self.register_buffer("gain", gain)

    def predict(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``(next_obs, std)`` with ``std`` all zeros."""
        nxt = obs + action.to(obs.dtype) @ self.gain.to(obs.dtype)
        return nxt, torch.zeros_like(nxt)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        nxt, std = self.predict(tensordict.get(self.in_keys[0]), tensordict.get(self.in_keys[1]))
        tensordict.set(self.out_keys[0], nxt)
        tensordict.set(self.out_keys[1], std)
        return tensordict


class QuadraticReward(TensorDictModuleBase):
    """An ensemble of quadratic rewards: member ``e`` is ``-(1 + spread*e) ||s - goal||^2``.

    With ``action_cost > 0`` it also subtracts ``action_cost * ||a||^2`` and
    reports ``action_dim``; otherwise it is state-only (``action_dim is None``).

    Args:
        goal: the goal state.
        num_members: the ensemble size ``E``.
        spread: how much the members' scales differ.
        action_cost: the weight of the action penalty.
        obs_key: the state key.
        action_key: the action key.
        out_key: where :meth:`forward` writes the member mean ``[..., 1]``.
        members_key: where :meth:`forward` writes the members ``[..., E]``.

    Examples:
        >>> import torch
        >>> QuadraticReward(goal=(0.0, 0.0), num_members=2).members(torch.ones(2))
        tensor([-2.0000, -2.2000])
    """

    def __init__(
        self,
        goal: Sequence[float] = (1.0, 0.0),
        num_members: int = 1,
        spread: float = 0.1,
        action_cost: float = 0.0,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.REWARD_HAT,
        members_key: NestedKey = keys.REWARD_MEMBERS,
    ) -> None:
        if num_members < 1:
            raise ValueError(f"num_members must be >= 1, got {num_members}")
        if action_cost < 0:
            raise ValueError(f"action_cost must be >= 0, got {action_cost}")
        super().__init__()
        self.num_members = num_members
        self.action_cost = float(action_cost)
        self.action_dim = len(goal) if action_cost > 0 else None
        self.in_keys = [obs_key] + ([action_key] if action_cost > 0 else [])
        self.out_keys = [out_key, members_key]
        self.register_buffer("goal", torch.as_tensor(goal, dtype=torch.float32))
        self.register_buffer("scales", 1.0 + spread * torch.arange(num_members, dtype=torch.float32))

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Per-member rewards ``[..., E]``."""
        dist = ((obs - self.goal.to(obs.dtype)) ** 2).sum(-1, keepdim=True)
        out = -dist * self.scales.to(obs.dtype)
        if self.action_cost > 0 and action is not None:
            out = out - self.action_cost * (action**2).sum(-1, keepdim=True)
        return out

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.in_keys[1]) if len(self.in_keys) > 1 else None
        members = self.members(tensordict.get(self.in_keys[0]), action)
        tensordict.set(self.out_keys[0], members.mean(-1, keepdim=True))
        tensordict.set(self.out_keys[1], members)
        return tensordict


class NormBonus(TensorDictModuleBase):
    """A stand-in exploration bonus: the Euclidean norm of the state.

    Args:
        obs_key: the state key.
        out_key: where :meth:`forward` writes the bonus ``[..., 1]``.

    Examples:
        >>> import torch
        >>> NormBonus().bonus(torch.tensor([[3.0, 4.0]]))
        tensor([5.])
    """

    def __init__(self, obs_key: NestedKey = keys.OBS, out_key: NestedKey = keys.RND_BONUS) -> None:
        super().__init__()
        self.in_keys = [obs_key]
        self.out_keys = [out_key]

    def bonus(self, obs: torch.Tensor) -> torch.Tensor:
        """The bonus per state ``[...]``."""
        return obs.norm(dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.bonus(tensordict.get(self.in_keys[0])).unsqueeze(-1))
        return tensordict


def make_toy_model_env(
    goal: Sequence[float] = (1.0, 0.0),
    dt: float = 0.25,
    bound: float = 1.0,
    num_members: int = 1,
    rnd_weight: float = 0.0,
):
    """A 2-D point-mass :class:`~moprl.envs.model_env.LearnedModelEnv` with a quadratic reward.

    Args:
        goal: the goal of the reward.
        dt: the dynamics gain.
        bound: actions are bounded to ``[-bound, bound]^2``.
        num_members: the size of the reward ensemble.
        rnd_weight: if positive, a :class:`NormBonus` is added with this weight.

    Returns:
        env (LearnedModelEnv): the model env.

    Examples:
        >>> env = make_toy_model_env(num_members=3)
        >>> env.full_reward_spec[keys.REWARD_MEMBERS].shape
        torch.Size([3])
    """
    from moprl.envs.model_env import LearnedModelEnv

    return LearnedModelEnv(
        PointMassDynamics(dt=dt),
        QuadraticReward(goal=goal, num_members=num_members),
        action_spec=Bounded(-bound, bound, shape=(2,)),
        rnd=NormBonus() if rnd_weight > 0 else None,
        rnd_weight=rnd_weight,
    )
