"""The learned reward: an ensemble of ``E`` MLP members (authors: 3 × 3×512 SELU).

Each member maps one step's input to a scalar reward. The input is chosen by
arguments:

* state only (``action_dim=None``): ``r(s_t)``;
* state and action (``action_dim=d``): ``r(s_t, a_t)``;
* ``frame_stack=k``: the reward of step ``t`` sees steps ``t-k+1 .. t``
  (their states, and actions if used), oldest first, concatenated. Steps
  before the start are padded by repeating the first step. Stacking runs
  along the **time dim**, which is dim ``-2`` of the tensors (the last batch
  dim of a tensordict), so with ``frame_stack > 1`` inputs must carry a time
  dim: ``[..., T, obs_dim]``. With ``frame_stack=1`` any batch shape works.

Inputs can be z-scored per feature (:meth:`RewardEnsemble.fit_input_normalizer`,
from the exploration data, say), which matters when the features are on very
different scales: the itch task's offsets are centimetres and its force is
newtons. Until fitted the normaliser is the identity. Its statistics are
buffers, so they travel in ``state_dict()`` and checkpoints.

Per the key convention, in an imagined trajectory ``OBS[t]`` is the state
reached after ``ACTION[t]`` and the reward of step ``t`` is
``r(OBS[t], ACTION[t])``.

The members run as a python loop (see ``benchmarks/ensemble_speed.py``).

Examples:
    >>> import torch
    >>> from moprl.models import RewardEnsemble
    >>> reward = RewardEnsemble(obs_dim=2, num_cells=16, depth=2)
    >>> reward.members(torch.zeros(4, 30, 2)).shape
    torch.Size([4, 30, 3])
"""

from __future__ import annotations

import os

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from moprl import keys
from moprl.models.checkpointing import ConfigCheckpoint, _activation_name, read_model_checkpoint
from moprl.models.dynamics import MLPEnsemble, check_positive_int
from moprl.models.normalizer import Normalizer, check_features

__all__ = ["RewardEnsemble", "stack_frames"]


def stack_frames(x: torch.Tensor, k: int) -> torch.Tensor:
    """Concatenate each step with its ``k-1`` predecessors along the time dim ``-2``.

    Steps before the first are padded by repeating the first step.

    Args:
        x: ``[..., T, F]``.
        k: the number of stacked steps.

    Returns:
        ``[..., T, k * F]``, oldest step first.

    Examples:
        >>> import torch
        >>> stack_frames(torch.tensor([[1.0], [2.0], [3.0]]), 2)
        tensor([[1., 1.],
                [1., 2.],
                [2., 3.]])
    """
    if k == 1:
        return x
    if x.ndim < 2:
        raise ValueError(f"frame stacking needs a time dim: inputs shaped [..., T, F], got {tuple(x.shape)}")
    first = x[..., :1, :].expand(*x.shape[:-2], k - 1, x.shape[-1])
    padded = torch.cat([first, x], -2)  # [..., T+k-1, F]
    windows = padded.unfold(-2, k, 1)  # [..., T, F, k]
    return windows.transpose(-1, -2).reshape(*x.shape[:-1], k * x.shape[-1])


class RewardEnsemble(ConfigCheckpoint, TensorDictModuleBase):
    """An ensemble of learned per-step rewards.

    ``forward(td)`` reads ``obs_key`` ``[..., obs_dim]`` (and ``action_key``
    ``[..., action_dim]`` when ``action_dim`` is set) and writes ``out_key``
    ``[..., 1]`` (mean over members) and ``members_key`` ``[..., E]``.

    Args:
        obs_dim: observation size.
        action_dim: action size, or ``None`` for a state-only reward.
        num_members: ensemble size ``E`` (authors: 3).
        num_cells: hidden width (authors: 512).
        depth: hidden layers (authors: 3).
        activation: hidden activation class (authors: SELU).
        frame_stack: the number of consecutive steps each reward sees (see the
            module docstring; needs a time dim when > 1).
        obs_key: key of the observation.
        action_key: key of the action.
        out_key: key of the mean reward.
        members_key: key of the per-member rewards.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> reward = RewardEnsemble(2, action_dim=2, num_cells=16, depth=2, frame_stack=2)
        >>> td = TensorDict({keys.OBS: torch.zeros(5, 2, 30, 2), keys.ACTION: torch.zeros(5, 2, 30, 2)}, [5, 2, 30])
        >>> reward(td)[keys.REWARD_HAT].shape, td[keys.REWARD_MEMBERS].shape
        (torch.Size([5, 2, 30, 1]), torch.Size([5, 2, 30, 3]))
        >>> reward.trajectory_returns(td).shape  # pairs [B, 2, H] -> [B, 2, E]
        torch.Size([5, 2, 3])
        >>> reward.fit_input_normalizer(torch.randn(100, 2) * 0.05, torch.rand(100, 2) * 2 - 1)
        >>> bool(reward.input_normalizer.fitted)
        True
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int | None = None,
        num_members: int = 3,
        num_cells: int = 512,
        depth: int = 3,
        activation: type[nn.Module] = nn.SELU,
        frame_stack: int = 1,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.REWARD_HAT,
        members_key: NestedKey = keys.REWARD_MEMBERS,
    ) -> None:
        super().__init__()
        check_positive_int(obs_dim, "obs_dim")
        if action_dim is not None:
            check_positive_int(action_dim, "action_dim")
        check_positive_int(num_members, "num_members")
        check_positive_int(num_cells, "num_cells")
        check_positive_int(depth, "depth")
        check_positive_int(frame_stack, "frame_stack")
        self._config = {
            "obs_dim": obs_dim,
            "action_dim": action_dim,
            "num_members": num_members,
            "num_cells": num_cells,
            "depth": depth,
            "activation": _activation_name(activation),
            "frame_stack": frame_stack,
            "obs_key": obs_key,
            "action_key": action_key,
            "out_key": out_key,
            "members_key": members_key,
        }
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.num_members = num_members
        self.frame_stack = frame_stack
        self.obs_key, self.action_key = obs_key, action_key
        self.out_key, self.members_key = out_key, members_key
        self.in_keys = [obs_key] if action_dim is None else [obs_key, action_key]
        self.out_keys = [out_key, members_key]
        step_dim = obs_dim + (action_dim or 0)
        # per-step features, before frame stacking; constant features are left unscaled
        self.input_normalizer = Normalizer(step_dim, constant_std=1.0)
        self.net = MLPEnsemble(
            step_dim * frame_stack,
            1,
            num_members=num_members,
            num_cells=num_cells,
            depth=depth,
            activation=activation,
        )

    @property
    def uses_action(self) -> bool:
        """Whether the reward reads the action."""
        return self.action_dim is not None

    def _step_features(self, obs: torch.Tensor, action: torch.Tensor | None, min_batch_dims: int = 0) -> torch.Tensor:
        """One step's input features ``[..., obs_dim (+ action_dim)]``, checked."""
        check_features(obs, self.obs_key, self.obs_dim, min_batch_dims=min_batch_dims)
        if self.action_dim is None:
            return obs
        if action is None:
            raise ValueError(f"this RewardEnsemble reads the action: {self.action_key!r} is missing")
        check_features(action, self.action_key, self.action_dim)
        if action.shape[:-1] != obs.shape[:-1]:
            raise ValueError(
                f"{self.action_key!r} batch shape {tuple(action.shape[:-1])} differs from "
                f"{self.obs_key!r} batch shape {tuple(obs.shape[:-1])}"
            )
        return torch.cat([obs, action.to(obs.dtype)], -1)

    def _inputs(self, obs: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        x = self._step_features(obs, action, min_batch_dims=1 if self.frame_stack > 1 else 0)
        return stack_frames(self.input_normalizer.normalize(x), self.frame_stack)

    @torch.no_grad()
    def fit_input_normalizer(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> None:
        """Fit the per-feature z-score of the inputs to data (all leading dims pooled).

        Features that do not vary in the data keep std 1 (only their mean is
        removed). Fit once, before training: refitting later changes what the
        trained weights see.

        Args:
            obs: ``[..., obs_dim]`` states, as the reward reads them (for
                transitions, the state reached after the action).
            action: ``[..., action_dim]``, required when the reward reads actions.

        Raises:
            ValueError: on a missing action, mismatched shapes or non-finite data.
        """
        self.input_normalizer.fit(self._step_features(obs, action).float())

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs) -> None:
        # checkpoints written before the input normaliser existed load with the identity statistics
        norm = prefix + "input_normalizer."
        if not any(k.startswith(norm) for k in state_dict) and any(k.startswith(prefix + "net.") for k in state_dict):
            for name, buf in self.input_normalizer.named_buffers():
                state_dict[norm + name] = torch.zeros_like(buf) if name != "std" else torch.ones_like(buf)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def members(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Per-member per-step rewards ``[..., E]`` (the planner's hot path).

        Autocast-safe; returns ``obs``'s dtype.

        Args:
            obs: ``[..., obs_dim]`` (``[..., T, obs_dim]`` when ``frame_stack > 1``).
            action: ``[..., action_dim]`` when the reward reads actions, else ignored.

        Returns:
            ``[..., E]``.
        """
        out = self.net(self._inputs(obs, action))  # [E, ..., 1]
        return out.squeeze(-1).movedim(0, -1).to(obs.dtype)

    def members_each(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Member ``k`` on its own batch ``obs[k]``: ``[E, ..., obs_dim]`` -> ``[E, ...]``.

        Used to train each member on its own bootstrap resample.
        """
        x = self._inputs(obs, action)
        return self.net.forward_each(x).squeeze(-1).to(obs.dtype)

    def returns(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Per-member returns of trajectories ``[..., H, obs_dim]`` -> ``[..., E]`` (sum over ``H``)."""
        return self.members(obs, action).sum(-2)

    def _read(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        obs = tensordict.get(self.obs_key, None)
        if obs is None:
            raise KeyError(f"RewardEnsemble needs key {self.obs_key!r} in the input tensordict")
        action = None
        if self.uses_action:
            action = tensordict.get(self.action_key, None)
            if action is None:
                raise KeyError(f"RewardEnsemble needs key {self.action_key!r} in the input tensordict")
        return obs, action

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``out_key`` ``[..., 1]`` and ``members_key`` ``[..., E]`` into ``tensordict``."""
        members = self.members(*self._read(tensordict))
        tensordict.set(self.members_key, members)
        tensordict.set(self.out_key, members.mean(-1, keepdim=True))
        return tensordict

    def trajectory_returns(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Per-member returns: the rewards summed over the last batch dim (time).

        Items with batch ``[..., H]`` give ``[..., E]``; pairs ``[..., 2, H]``
        give ``[..., 2, E]``.

        Args:
            tensordict: trajectories with at least one batch dim (time last).

        Returns:
            The per-member returns.
        """
        if tensordict.batch_dims < 1:
            raise ValueError("trajectory_returns needs a tensordict with a time batch dim, got batch_size=[]")
        return self.returns(*self._read(tensordict))

    # ----------------------------------------------------------- save/load
    @classmethod
    def load(cls, path: str | os.PathLike) -> RewardEnsemble:
        """Rebuild a model saved by :meth:`save` (``torch.load(..., weights_only=True)``)."""
        cfg, ckpt = read_model_checkpoint(cls, path, ("obs_key", "action_key", "out_key", "members_key"))
        model = cls(**cfg)
        model.load_state_dict(ckpt["state_dict"])
        return model
