"""One member of :class:`~moprl.models.SequenceRewardEnsemble`: encoder, TorchRL ``LSTMModule``, reward head.

The member's ``LSTMModule`` wrapper is kept out of the module tree (its
``nn.LSTM``, whose weights it uses, is registered here as ``lstm``), so
:func:`torchrl.modules.utils.get_primers_from_module` does not find one primer
per member with this file's private keys; the ensemble's own
``make_tensordict_primer`` registers the stacked state instead.

Examples:
    >>> import torch
    >>> from moprl.models.sequence_member import SequenceRewardMember
    >>> member = SequenceRewardMember((2,), hidden_size=4, num_cells=4)
    >>> x = member.encode(torch.zeros(3, 5, 2))
    >>> r, h, c = member.sequence(x, torch.zeros(3, 5, dtype=torch.bool))
    >>> r.shape, h.shape
    (torch.Size([3, 5]), torch.Size([3, 1, 4]))
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import LSTMModule, set_recurrent_mode

from moprl import keys
from moprl.models.dynamics import check_positive_int

__all__ = ["SequenceRewardMember", "check_obs_shape"]

# the keys of the private tensordict the member's LSTMModule runs on (never seen outside this file)
_FEAT, _OUT, _H, _C = "features", "lstm_out", "h", "c"
_NEXT_H, _NEXT_C = (keys.NEXT, _H), (keys.NEXT, _C)


def check_obs_shape(obs_shape: int | Sequence[int]) -> tuple[int, ...]:
    """``(obs_dim,)`` for an int (vector features), ``(C, H, W)`` for frames; the error names the bad entry.

    Examples:
        >>> check_obs_shape(3), check_obs_shape((1, 64, 64))
        ((3,), (1, 64, 64))
    """
    if isinstance(obs_shape, int) and not isinstance(obs_shape, bool):
        return (check_positive_int(obs_shape, "obs_shape"),)
    shape = tuple(obs_shape)
    if len(shape) != 3:
        raise ValueError(f"obs_shape must be an int (vector features) or (C, H, W) (frames), got {obs_shape!r}")
    for n, v in zip(("C", "H", "W"), shape, strict=True):
        check_positive_int(v, f"obs_shape's {n}")
    return shape


def _conv_encoder(shape: tuple[int, ...], channels: Sequence[int], out: int, act: type[nn.Module]) -> nn.Module:
    """3x3 stride-2 convolutions (each halves H and W), then a linear layer to ``out`` features."""
    layers: list[nn.Module] = []
    c_in = shape[0]
    for c in channels:
        layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), act()]
        c_in = c
    layers.append(nn.Flatten())
    with torch.no_grad():
        flat = nn.Sequential(*layers)(torch.zeros(1, *shape)).shape[-1]
    return nn.Sequential(*layers, nn.Linear(flat, out), act())


def _mlp_encoder(in_features: int, num_cells: int, depth: int, act: type[nn.Module]) -> nn.Module:
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [nn.Linear(in_features if i == 0 else num_cells, num_cells), act()]
    return nn.Sequential(*layers)


class SequenceRewardMember(nn.Module):
    """Encoder -> ``LSTMModule`` -> linear head: per-step rewards of a sequence, or of one step with its state.

    Args:
        obs_shape: ``(obs_dim,)`` or ``(C, H, W)`` (see :func:`check_obs_shape`).
        action_dim: action size, or ``None``.
        hidden_size: the LSTM's hidden size.
        num_layers: the LSTM's layers.
        num_cells: the encoder's width (the LSTM's input size).
        depth: hidden layers of the vector encoder (frames: one layer after the convolutions if actions are read).
        conv_channels: channels of the frames encoder's stride-2 convolutions.
        activation: the encoder's activation class.
    """

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        action_dim: int | None = None,
        hidden_size: int = 64,
        num_layers: int = 1,
        num_cells: int = 64,
        depth: int = 1,
        conv_channels: Sequence[int] = (16, 32, 32),
        activation: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        self.obs_shape = tuple(obs_shape)
        self.is_frames = len(self.obs_shape) == 3
        self.hidden_size, self.num_layers = hidden_size, num_layers
        a = action_dim or 0
        if self.is_frames:
            self.frames = _conv_encoder(self.obs_shape, conv_channels, num_cells, activation)
            self.joint = _mlp_encoder(num_cells + a, num_cells, 1, activation) if a else nn.Identity()
        else:
            self.joint = _mlp_encoder(self.obs_shape[0] + a, num_cells, depth, activation)
        wrapper = LSTMModule(
            input_size=num_cells, hidden_size=hidden_size, num_layers=num_layers,
            in_keys=[_FEAT, _H, _C], out_keys=[_OUT, _NEXT_H, _NEXT_C],
        )
        self.lstm = wrapper.lstm
        self._module = (wrapper,)  # a tuple: not a submodule (see the module docstring)
        self.head = nn.Linear(hidden_size, 1)

    def encode(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """The LSTM inputs ``[..., num_cells]`` of checked ``obs`` ``[..., *obs_shape]`` (frames: uint8 / 255)."""
        if not self.is_frames:
            return self.joint(obs if action is None else torch.cat([obs, action.to(obs.dtype)], -1))
        x = obs.float() / 255.0 if obs.dtype == torch.uint8 else obs.float()
        f = self.frames(x.reshape(-1, *self.obs_shape)).reshape(*obs.shape[:-3], -1)
        return self.joint(f if action is None else torch.cat([f, action.to(f.dtype)], -1))

    def _zeros(self, *lead: int, like: torch.Tensor) -> torch.Tensor:
        return like.new_zeros(*lead, self.num_layers, self.hidden_size)

    def sequence(
        self, x: torch.Tensor, is_init: torch.Tensor, h0: torch.Tensor | None = None, c0: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``LSTMModule`` in recurrent mode on ``x`` ``[N, T, num_cells]``.

        Args:
            x: the encoded steps.
            is_init: bool ``[N, T]``; the state resets to zero where True (step 0 included).
            h0, c0: optional initial states ``[N, num_layers, hidden]`` (zeros when ``None``).

        Returns:
            rewards ``[N, T]`` and the final states ``[N, num_layers, hidden]``.
        """
        n, t = x.shape[:2]
        h, c = self._zeros(n, t, like=x), self._zeros(n, t, like=x)
        if h0 is not None:  # recurrent mode reads the state at step 0 (and zeros at later resets)
            keep = (~is_init[:, 0]).to(x.dtype)[:, None, None]
            h[:, 0], c[:, 0] = h0 * keep, c0 * keep
        td = TensorDict({_FEAT: x, _H: h, _C: c, keys.IS_INIT: is_init.unsqueeze(-1)}, batch_size=[n, t])
        with set_recurrent_mode(True):
            td = self._module[0](td)
        r = self.head(td.get(_OUT)).squeeze(-1)
        return r, td.get(_NEXT_H)[:, -1], td.get(_NEXT_C)[:, -1]

    def step(
        self, x: torch.Tensor, h: torch.Tensor | None, c: torch.Tensor | None, is_init: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``LSTMModule`` in step mode on ``x`` ``[N, num_cells]``; ``is_init`` ``[N, 1]`` zeros the incoming state.

        Returns:
            rewards ``[N]`` and the next states ``[N, num_layers, hidden]``.
        """
        n = x.shape[0]
        if h is None:
            h, c = self._zeros(n, like=x), self._zeros(n, like=x)
        td = TensorDict({_FEAT: x, _H: h, _C: c, keys.IS_INIT: is_init}, [n])
        with set_recurrent_mode(False):
            td = self._module[0](td)
        return self.head(td.get(_OUT)).squeeze(-1), td.get(_NEXT_H), td.get(_NEXT_C)

    def state_spec(self) -> TensorSpec:
        """The spec of one state ``[num_layers, hidden]``, from ``LSTMModule.make_tensordict_primer()``."""
        return self._module[0].make_tensordict_primer().primers[_H]
