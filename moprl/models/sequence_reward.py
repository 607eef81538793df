"""The sequence reward: an ensemble of ``E`` LSTM rewards over the observation sequence (the paper's image reward).

Each member encodes every step's observation (an MLP on vector features, or a
small conv net on ``[1, H, W]`` frames), runs a TorchRL
:class:`~torchrl.modules.LSTMModule` over the steps, and maps each LSTM output
to a per-step reward ``r_t`` with a linear head. ``r_t`` depends on the steps
``0 .. t`` of the segment, so the return ``sum_t r_t`` can rank segments by the
*order* of their steps, which no per-step (Markov) reward of the same features
can.

Two ways to run it, both through the members' ``LSTMModule``:

* **sequence mode** (:meth:`SequenceRewardEnsemble.members`,
  :meth:`~SequenceRewardEnsemble.returns`, ``forward`` under
  ``torchrl.modules.set_recurrent_mode(True)``): whole segments
  ``[..., T, *obs_shape]``, the LSTM state starting at zero (or at a given
  state) and resetting wherever ``is_init`` is True. Training, query scoring
  and the information gain use it, with the same ``members(obs, action)``
  contract as :class:`~moprl.models.RewardEnsemble`.
* **step mode** (``forward`` outside that context, the default): one step
  ``[*B, *obs_shape]`` plus the recurrent state ``[*B, E, num_layers, hidden]``
  in (``state_keys``) and the next state out (``next_state_keys``), as a model
  env carries it through a rollout; :meth:`~SequenceRewardEnsemble.make_tensordict_primer`
  registers the state in an env's specs. Step by step it gives the sequence
  mode's rewards.

Per the key convention the reward of step ``t`` reads ``OBS[t]``, the state
reached after ``ACTION[t]``.

The members (:class:`~moprl.models.sequence_member.SequenceRewardMember`)
hide their ``LSTMModule`` wrappers from the module tree, so
:func:`torchrl.modules.utils.get_primers_from_module` finds one primer: this
ensemble's, with the stacked state.

Examples:
    >>> import torch
    >>> from moprl.models import SequenceRewardEnsemble
    >>> reward = SequenceRewardEnsemble(2, hidden_size=8, num_cells=8)
    >>> reward.members(torch.zeros(4, 30, 2)).shape
    torch.Size([4, 30, 3])
    >>> reward.returns(torch.zeros(4, 2, 30, 2)).shape  # pairs [B, 2, T] -> [B, 2, E]
    torch.Size([4, 2, 3])
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Unbounded
from torchrl.envs.transforms import TensorDictPrimer
from torchrl.modules import recurrent_mode

from moprl import keys
from moprl.models.checkpointing import ConfigCheckpoint, _activation_name, _as_key, read_model_checkpoint
from moprl.models.dynamics import check_positive_int
from moprl.models.normalizer import Normalizer, check_features
from moprl.models.sequence_member import SequenceRewardMember, check_obs_shape

__all__ = ["SequenceRewardEnsemble"]


class SequenceRewardEnsemble(ConfigCheckpoint, TensorDictModuleBase):
    """An ensemble of LSTM rewards over observation sequences, run as a sequence or step by step.

    ``forward(td)`` in step mode reads ``obs_key`` ``[*B, *obs_shape]`` (and
    ``action_key`` when ``action_dim`` is set), the state under ``state_keys``
    (zeros when absent) and ``is_init_key`` ``[*B, 1]`` (False when absent),
    and writes ``out_key`` ``[*B, 1]`` (the mean over members), ``members_key``
    ``[*B, E]`` and the next state under ``next_state_keys``. Under
    ``torchrl.modules.set_recurrent_mode(True)`` it reads a time dim (the last
    batch dim) and writes per-step rewards ``[..., T, 1]`` / ``[..., T, E]``;
    the state under ``state_keys`` is read at step 0, and the next state is
    written at the last step (zeros before it, as ``LSTMModule`` does).

    Args:
        obs_shape: an int for vector features ``[..., obs_dim]`` (the video
            model's latent features, say), or ``(C, H, W)`` for frames (uint8
            in ``[0, 255]``, scaled by 1/255, or floats in ``[0, 1]``).
        action_dim: action size, or ``None`` for a reward of the observations only.
        num_members: ensemble size ``E``.
        hidden_size: the LSTM's hidden size.
        num_layers: the LSTM's layers.
        num_cells: the encoder's width (its output is the LSTM's input).
        depth: hidden layers of the vector encoder (ignored for frames).
        conv_channels: channels of the frames encoder's stride-2 convolutions.
        activation: the encoder's activation class (a ``torch.nn`` class).
        obs_key: key of the observation.
        action_key: key of the action.
        out_key: key of the mean reward.
        members_key: key of the per-member rewards.
        state_keys: keys of the LSTM hidden and cell states read in step mode.
        next_state_keys: keys the next states are written to (default
            ``("next", key)`` of each ``state_keys``, as ``LSTMModule`` does).
        is_init_key: key of the episode-start marker.

    Raises:
        ValueError: on non-positive sizes or a bad ``obs_shape``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.modules import set_recurrent_mode
        >>> from moprl import keys
        >>> reward = SequenceRewardEnsemble(2, num_members=2, hidden_size=8, num_cells=8)
        >>> td = TensorDict({keys.OBS: torch.randn(5, 2)}, [5])
        >>> reward(td)[keys.REWARD_HAT].shape, td[keys.NEXT_REWARD_STATE_H].shape  # step mode
        (torch.Size([5, 1]), torch.Size([5, 2, 1, 8]))
        >>> seq = TensorDict({keys.OBS: torch.randn(5, 7, 2)}, [5, 7])
        >>> with set_recurrent_mode(True):
        ...     reward(seq)[keys.REWARD_MEMBERS].shape
        torch.Size([5, 7, 2])
        >>> frames = SequenceRewardEnsemble((1, 16, 16), num_members=2, hidden_size=8, num_cells=8)
        >>> frames.members(torch.zeros(3, 6, 1, 16, 16, dtype=torch.uint8)).shape
        torch.Size([3, 6, 2])
    """

    def __init__(
        self,
        obs_shape: int | Sequence[int],
        action_dim: int | None = None,
        num_members: int = 3,
        hidden_size: int = 64,
        num_layers: int = 1,
        num_cells: int = 64,
        depth: int = 1,
        conv_channels: Sequence[int] = (16, 32, 32),
        activation: type[nn.Module] = nn.ReLU,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.REWARD_HAT,
        members_key: NestedKey = keys.REWARD_MEMBERS,
        state_keys: Sequence[NestedKey] = (keys.REWARD_STATE_H, keys.REWARD_STATE_C),
        next_state_keys: Sequence[NestedKey] | None = None,
        is_init_key: NestedKey = keys.IS_INIT,
    ) -> None:
        super().__init__()
        shape = check_obs_shape(obs_shape)
        if action_dim is not None:
            check_positive_int(action_dim, "action_dim")
        for v, n in ((num_members, "num_members"), (hidden_size, "hidden_size"), (num_layers, "num_layers"),
                     (num_cells, "num_cells"), (depth, "depth")):
            check_positive_int(v, n)
        conv_channels = tuple(conv_channels)
        if not conv_channels:
            raise ValueError("conv_channels must name at least one convolution")
        for c in conv_channels:
            check_positive_int(c, "conv_channels' entries")
        state_keys = tuple(state_keys)
        next_state_keys = (
            tuple((keys.NEXT, *((k,) if isinstance(k, str) else tuple(k))) for k in state_keys)
            if next_state_keys is None else tuple(next_state_keys)
        )
        if len(state_keys) != 2 or len(next_state_keys) != 2:
            raise ValueError("state_keys and next_state_keys must each name two keys (hidden, cell)")
        self._config = {
            "obs_shape": list(shape) if len(shape) > 1 else shape[0],
            "action_dim": action_dim,
            "num_members": num_members,
            "hidden_size": hidden_size,
            "num_layers": num_layers,
            "num_cells": num_cells,
            "depth": depth,
            "conv_channels": list(conv_channels),
            "activation": _activation_name(activation),
            "obs_key": obs_key,
            "action_key": action_key,
            "out_key": out_key,
            "members_key": members_key,
            "state_keys": list(state_keys),
            "next_state_keys": list(next_state_keys),
            "is_init_key": is_init_key,
        }
        self.obs_shape = shape
        self.is_frames = len(shape) == 3
        self.obs_dim = shape[0] if not self.is_frames else None
        self.action_dim = action_dim
        self.num_members = num_members
        self.hidden_size, self.num_layers = hidden_size, num_layers
        self.obs_key, self.action_key = obs_key, action_key
        self.out_key, self.members_key = out_key, members_key
        self.state_keys, self.next_state_keys = state_keys, next_state_keys
        self.is_init_key = is_init_key
        self.in_keys = [obs_key] + ([action_key] if action_dim is not None else []) + [*state_keys, is_init_key]
        self.out_keys = [out_key, members_key, *next_state_keys]
        # vector features are z-scored (identity until fitted); frames are scaled by the members
        self.input_normalizer = Normalizer(shape[0] + (action_dim or 0), constant_std=1.0) if not self.is_frames \
            else None
        self.nets = nn.ModuleList(
            SequenceRewardMember(shape, action_dim, hidden_size, num_layers, num_cells, depth, conv_channels,
                                 activation)
            for _ in range(num_members)
        )

    @property
    def uses_action(self) -> bool:
        """Whether the reward reads the action."""
        return self.action_dim is not None

    @property
    def state_shape(self) -> tuple[int, int, int]:
        """The shape of each recurrent state after the batch dims: ``(E, num_layers, hidden_size)``."""
        return (self.num_members, self.num_layers, self.hidden_size)

    # ------------------------------------------------------------ inputs
    def _check(self, obs: torch.Tensor, action: torch.Tensor | None, min_batch_dims: int) -> None:
        if self.is_frames:
            if not isinstance(obs, torch.Tensor):
                raise TypeError(f"{self.obs_key!r} must be a torch.Tensor, got {type(obs).__name__}")
            if obs.dtype != torch.uint8 and not obs.is_floating_point():
                raise TypeError(f"{self.obs_key!r} frames must be uint8 or floating point, got {obs.dtype}")
            if obs.ndim < 3 + min_batch_dims or tuple(obs.shape[-3:]) != self.obs_shape:
                lead = "*, " * min_batch_dims + "..., "
                raise ValueError(
                    f"{self.obs_key!r} must be shaped [{lead}{', '.join(map(str, self.obs_shape))}], "
                    f"got {tuple(obs.shape)}"
                )
        else:
            check_features(obs, self.obs_key, self.obs_shape[0], min_batch_dims=min_batch_dims)
        if self.action_dim is None:
            return
        if action is None:
            raise ValueError(f"this SequenceRewardEnsemble reads the action: {self.action_key!r} is missing")
        check_features(action, self.action_key, self.action_dim)
        lead = obs.shape[: obs.ndim - len(self.obs_shape)]
        if action.shape[:-1] != lead:
            raise ValueError(
                f"{self.action_key!r} batch shape {tuple(action.shape[:-1])} differs from "
                f"{self.obs_key!r} batch shape {tuple(lead)}"
            )

    def _encode(self, m: int, obs: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        """Member ``m``'s LSTM inputs ``[..., num_cells]`` for checked ``obs`` ``[..., *obs_shape]``."""
        if self.is_frames:
            return self.nets[m].encode(obs, action)
        x = obs if action is None else torch.cat([obs, action.to(obs.dtype)], -1)
        return self.nets[m].encode(self.input_normalizer.normalize(x))  # obs and action z-scored jointly

    @torch.no_grad()
    def fit_input_normalizer(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> None:
        """Fit the per-feature z-score of vector inputs to data (all leading dims pooled).

        Fit once, before training (refitting later changes what the trained weights see).

        Args:
            obs: ``[..., obs_dim]`` features.
            action: ``[..., action_dim]``, required when the reward reads actions.

        Raises:
            ValueError: for a frames reward (frames are only scaled), on bad shapes or non-finite data.
        """
        if self.is_frames:
            raise ValueError("fit_input_normalizer is for vector features; frames are scaled by 1/255")
        self._check(obs, action, 0)
        x = obs if action is None else torch.cat([obs, action.to(obs.dtype)], -1)
        self.input_normalizer.fit(x.float())

    # ------------------------------------------------------- the members
    def _sequence(
        self,
        obs: torch.Tensor,
        action: torch.Tensor | None,
        is_init: torch.Tensor | None,
        state: tuple[torch.Tensor, torch.Tensor] | None,
        each: bool,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Per-step rewards ``[E, ..., T]`` and the final states ``[..., E, L, hidden]``."""
        self._check(obs, action, 1 + int(each))
        lead = obs.shape[: obs.ndim - len(self.obs_shape)]  # [(E,) ..., T]
        if each and lead[0] != self.num_members:
            raise ValueError(
                f"members_each expects {self.obs_key!r} with a leading dim of {self.num_members} members, "
                f"got {tuple(obs.shape)}"
            )
        batch, t = lead[int(each):-1], lead[-1]
        if is_init is None:
            init = torch.zeros(lead, dtype=torch.bool, device=obs.device)
        else:
            init = is_init.squeeze(-1) if is_init.shape == (*lead, 1) else is_init
            if tuple(init.shape) != tuple(lead) or init.dtype != torch.bool:
                raise ValueError(f"is_init must be a bool tensor shaped {list(lead)} (or [..., 1]), got "
                                 f"{tuple(is_init.shape)} {is_init.dtype}")
        rewards, hs, cs = [], [], []
        for m in range(self.num_members):
            o = obs[m] if each else obs
            a = None if action is None else (action[m] if each else action)
            i = init[m] if each else init
            x = self._encode(m, o, a)
            x = x.reshape(-1, t, x.shape[-1])
            h0 = c0 = None
            if state is not None:
                h0 = state[0][..., m, :, :].reshape(-1, self.num_layers, self.hidden_size)
                c0 = state[1][..., m, :, :].reshape(-1, self.num_layers, self.hidden_size)
            r, h, c = self.nets[m].sequence(x, i.reshape(-1, t), h0, c0)
            rewards.append(r.reshape(*batch, t))
            hs.append(h.reshape(*batch, self.num_layers, self.hidden_size))
            cs.append(c.reshape(*batch, self.num_layers, self.hidden_size))
        return torch.stack(rewards), (torch.stack(hs, -3), torch.stack(cs, -3))

    def members(
        self, obs: torch.Tensor, action: torch.Tensor | None = None, is_init: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Per-member per-step rewards of segments ``[..., T, *obs_shape]`` -> ``[..., T, E]`` (sequence mode).

        Each segment's LSTM state starts at zero and resets where ``is_init`` is True.

        Args:
            obs: ``[..., T, *obs_shape]``.
            action: ``[..., T, action_dim]`` when the reward reads actions, else ignored.
            is_init: optional bool ``[..., T]`` (or ``[..., T, 1]``) episode starts inside the segments.

        Returns:
            ``[..., T, E]``, in ``obs``'s dtype for float features (float32 for uint8 frames).
        """
        r, _ = self._sequence(obs, action if self.uses_action else None, is_init, None, each=False)
        return r.movedim(0, -1).to(obs.dtype if obs.is_floating_point() else torch.float32)

    def members_each(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Member ``k`` on its own batch ``obs[k]``: ``[E, ..., T, *obs_shape]`` -> ``[E, ..., T]``.

        Used to train each member on its own bootstrap resample.
        """
        r, _ = self._sequence(obs, action if self.uses_action else None, None, None, each=True)
        return r.to(obs.dtype if obs.is_floating_point() else torch.float32)

    def returns(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Per-member returns of segments ``[..., T, *obs_shape]`` -> ``[..., E]`` (sum over ``T``)."""
        return self.members(obs, action).sum(-2)

    def trajectory_returns(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Per-member returns of the segments in ``tensordict`` (time is its last batch dim): ``[..., E]``."""
        if tensordict.batch_dims < 1:
            raise ValueError("trajectory_returns needs a tensordict with a time batch dim, got batch_size=[]")
        obs, action = self._read(tensordict)
        return self.returns(obs, action)

    # ----------------------------------------------------------- forward
    def _read(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        obs = tensordict.get(self.obs_key, None)
        if obs is None:
            raise KeyError(f"SequenceRewardEnsemble needs key {self.obs_key!r} in the input tensordict")
        action = None
        if self.uses_action:
            action = tensordict.get(self.action_key, None)
            if action is None:
                raise KeyError(f"SequenceRewardEnsemble needs key {self.action_key!r} in the input tensordict")
        return obs, action

    def _read_state(self, tensordict: TensorDictBase, lead: torch.Size) -> tuple[torch.Tensor, torch.Tensor] | None:
        h, c = (tensordict.get(k, None) for k in self.state_keys)
        if h is None and c is None:
            return None
        if h is None or c is None:
            raise KeyError(f"SequenceRewardEnsemble found only one of its state keys {list(self.state_keys)}")
        for k, v in zip(self.state_keys, (h, c), strict=True):
            if tuple(v.shape) != (*lead, *self.state_shape):
                raise ValueError(f"{k!r} must be shaped {[*lead, *self.state_shape]}, got {tuple(v.shape)}")
        return h, c

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the rewards and next state (step mode; sequence mode under ``set_recurrent_mode(True)``)."""
        obs, action = self._read(tensordict)
        is_init = tensordict.get(self.is_init_key, None)
        if recurrent_mode():
            if tensordict.batch_dims < 1:
                raise ValueError("sequence mode needs a tensordict with a time batch dim, got batch_size=[]")
            lead = obs.shape[: obs.ndim - len(self.obs_shape)]
            state = self._read_state(tensordict, lead)
            state = None if state is None else (state[0][..., 0, :, :, :], state[1][..., 0, :, :, :])
            r, (h, c) = self._sequence(obs, action, is_init, state, each=False)
            r = r.movedim(0, -1)  # [..., T, E]
            pad = (slice(None),) * (len(lead) - 1)
            nh, nc = h.new_zeros(*lead, *self.state_shape), c.new_zeros(*lead, *self.state_shape)
            nh[pad + (-1,)], nc[pad + (-1,)] = h, c
        else:
            self._check(obs, action, 0)
            lead = obs.shape[: obs.ndim - len(self.obs_shape)]
            state = self._read_state(tensordict, lead)
            r, nh, nc = self._step(obs, action, is_init, state, lead)
        tensordict.set(self.members_key, r)
        tensordict.set(self.out_key, r.mean(-1, keepdim=True))
        tensordict.set(self.next_state_keys[0], nh)
        tensordict.set(self.next_state_keys[1], nc)
        return tensordict

    def _step(self, obs, action, is_init, state, lead) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step of every member through its ``LSTMModule``: rewards ``[*B, E]`` and next states."""
        n = lead.numel()
        if is_init is None:
            init = torch.zeros(n, 1, dtype=torch.bool, device=obs.device)
        else:
            if is_init.dtype != torch.bool or is_init.numel() != n:
                raise ValueError(f"{self.is_init_key!r} must be a bool tensor shaped {[*lead, 1]}, "
                                 f"got {tuple(is_init.shape)} {is_init.dtype}")
            init = is_init.reshape(n, 1)
        rewards, hs, cs = [], [], []
        for m in range(self.num_members):
            h = c = None
            if state is not None:
                h, c = (s[..., m, :, :].reshape(n, self.num_layers, self.hidden_size) for s in state)
            r, h, c = self.nets[m].step(self._encode(m, obs, action).reshape(n, -1), h, c, init)
            rewards.append(r)
            hs.append(h)
            cs.append(c)
        r = torch.stack(rewards, -1).reshape(*lead, self.num_members)
        shape = (*lead, *self.state_shape)
        return r, torch.stack(hs, -3).reshape(shape), torch.stack(cs, -3).reshape(shape)

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """A ``TensorDictPrimer`` that adds the recurrent state ``[E, num_layers, hidden]`` to an env's specs.

        The specs follow the members' ``LSTMModule.make_tensordict_primer()``,
        with the member dim in front. Append it to an env (with an
        ``InitTracker``) that the step-mode reward runs in.

        Examples:
            >>> from moprl import keys
            >>> reward = SequenceRewardEnsemble(2, num_members=2, hidden_size=8, num_cells=8)
            >>> reward.make_tensordict_primer().primers[keys.REWARD_STATE_H].shape
            torch.Size([2, 1, 8])
        """
        one = self.nets[0].state_spec()
        specs = {k: Unbounded(shape=(self.num_members, *one.shape), dtype=one.dtype) for k in self.state_keys}
        return TensorDictPrimer(specs, expand_specs=True)

    # ----------------------------------------------------------- save/load
    @classmethod
    def load(cls, path: str | os.PathLike) -> SequenceRewardEnsemble:
        """Rebuild a model saved by :meth:`save` (``torch.load(..., weights_only=True)``).

        Examples:
            >>> import os, tempfile, torch
            >>> reward = SequenceRewardEnsemble(2, num_members=2, hidden_size=8, num_cells=8)
            >>> path = os.path.join(tempfile.mkdtemp(), "reward.pt")
            >>> reward.save(path)
            >>> x = torch.randn(3, 5, 2)
            >>> torch.equal(SequenceRewardEnsemble.load(path).members(x), reward.members(x))
            True
        """
        cfg, ckpt = read_model_checkpoint(cls, path, ("obs_key", "action_key", "out_key", "members_key",
                                                      "is_init_key"))
        for k in ("state_keys", "next_state_keys"):
            cfg[k] = tuple(_as_key(v) for v in cfg[k])
        cfg["conv_channels"] = tuple(cfg["conv_channels"])
        model = cls(**cfg)
        model.load_state_dict(ckpt["state_dict"])
        return model
