"""The learned dynamics model: an MLP (or an ensemble of MLPs) predicting Δs from (s, a).

Inputs ``(s, a)`` and targets ``Δs = s' - s`` are z-scored with statistics
fitted from data (:meth:`DynamicsModel.fit_normalizer`) and kept in buffers.
The authors' model is one 3×512 swish MLP (``ensemble_size=1``); an ensemble
of ``E`` independently initialised members is an extension. The ensemble runs
as a python loop over members: ``benchmarks/ensemble_speed.py`` measured it
against ``tensordict.nn.EnsembleModule`` and ``torch.vmap`` over
``TensorDict.from_modules`` at our sizes, and the loop won 8 of 9 cases (by
5-15 %) at one thread on the 2-core CPU.

Examples:
    >>> import torch
    >>> from moprl.models import DynamicsModel
    >>> model = DynamicsModel(obs_dim=2, action_dim=2, num_cells=16, depth=2)
    >>> next_obs, std = model.predict(torch.zeros(5, 2), torch.zeros(5, 2))
    >>> next_obs.shape, std.shape
    (torch.Size([5, 2]), torch.Size([5, 2]))
"""

from __future__ import annotations

import os
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from moprl import keys
from moprl.models.checkpointing import (  # noqa: F401 (re-exported: older imports)
    ConfigCheckpoint,
    _activation_from_name,
    _activation_name,
    _as_key,
    read_model_checkpoint,
    save_model_checkpoint,
)
from moprl.models.normalizer import Normalizer, check_features

__all__ = ["DynamicsModel", "MLPEnsemble", "check_positive_int"]

def check_positive_int(value: Any, name: str) -> int:
    """Validate a positive integer argument; the error names it.

    Examples:
        >>> check_positive_int(3, "depth")
        3
        >>> check_positive_int(0, "depth")
        Traceback (most recent call last):
        ...
        ValueError: depth must be a positive int, got 0
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


class MLPEnsemble(nn.Module):
    """``num_members`` independently initialised :class:`torchrl.modules.MLP` members.

    A python loop over an ``nn.ModuleList``. With one member it calls the MLP
    directly.

    Args:
        in_features: input size.
        out_features: output size.
        num_members: the number of members ``E``.
        num_cells: hidden width.
        depth: the number of hidden layers.
        activation: the hidden activation class.

    Examples:
        >>> import torch
        >>> ens = MLPEnsemble(3, 1, num_members=4, num_cells=8, depth=2)
        >>> ens(torch.zeros(10, 3)).shape
        torch.Size([4, 10, 1])
        >>> ens.forward_each(torch.zeros(4, 10, 3)).shape
        torch.Size([4, 10, 1])
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        num_members: int = 1,
        num_cells: int = 512,
        depth: int = 3,
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        check_positive_int(num_members, "num_members")
        self.num_members = num_members
        self.members = nn.ModuleList(
            MLP(
                in_features=in_features,
                out_features=out_features,
                depth=depth,
                num_cells=num_cells,
                activation_class=activation,
            )
            for _ in range(num_members)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Every member on the same input ``[..., in]`` -> ``[E, ..., out]``."""
        if self.num_members == 1:
            return self.members[0](x).unsqueeze(0)
        return torch.stack([m(x) for m in self.members], 0)

    def forward_each(self, x: torch.Tensor) -> torch.Tensor:
        """Member ``k`` on ``x[k]``: ``[E, ..., in]`` -> ``[E, ..., out]`` (independent batches)."""
        if x.shape[0] != self.num_members:
            raise ValueError(
                f"forward_each expects a leading dim of {self.num_members} members, got {tuple(x.shape)}"
            )
        return torch.stack([m(xk) for m, xk in zip(self.members, x.unbind(0), strict=True)], 0)


class DynamicsModel(ConfigCheckpoint, TensorDictModuleBase):
    """Learned dynamics ``s' = s + Δ(s, a)`` with z-scored inputs and targets.

    ``forward(td)`` reads ``obs_key`` ``[..., obs_dim]`` and ``action_key``
    ``[..., action_dim]`` (any batch shape) and writes ``out_key`` (the
    predicted next observation, same shape as the observation) and ``std_key``
    ``[..., obs_dim]``: the std across ensemble members of their predicted next
    observations in original units (zeros for one member).

    Propagation across the ensemble:

    * ``"mean"``: the next observation is the members' mean;
    * ``"random"``: each sample takes one member drawn uniformly at random
      (pass a ``torch.Generator`` to :meth:`predict` for reproducibility;
      ``forward`` uses the global generator).

    Args:
        obs_dim: observation size.
        action_dim: action size.
        num_cells: hidden width (authors: 512).
        depth: the number of hidden layers (authors: 3).
        activation: hidden activation class (authors: swish = ``nn.SiLU``).
        ensemble_size: the number of members ``E`` (authors: 1).
        propagation: how samples are propagated through the ensemble.
        obs_key: key of the observation.
        action_key: key of the action.
        out_key: key written with the predicted next observation.
        std_key: key written with the ensemble std.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> model = DynamicsModel(2, 2, num_cells=16, depth=2, ensemble_size=3)
        >>> td = TensorDict({keys.OBS: torch.zeros(4, 7, 2), keys.ACTION: torch.ones(4, 7, 2)}, [4, 7])
        >>> model(td)[keys.NEXT_OBS].shape
        torch.Size([4, 7, 2])
        >>> td[keys.DYN_STD].shape
        torch.Size([4, 7, 2])
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        num_cells: int = 512,
        depth: int = 3,
        activation: type[nn.Module] = nn.SiLU,
        ensemble_size: int = 1,
        propagation: Literal["mean", "random"] = "mean",
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.NEXT_OBS,
        std_key: NestedKey = keys.DYN_STD,
    ) -> None:
        super().__init__()
        check_positive_int(obs_dim, "obs_dim")
        check_positive_int(action_dim, "action_dim")
        check_positive_int(num_cells, "num_cells")
        check_positive_int(depth, "depth")
        check_positive_int(ensemble_size, "ensemble_size")
        if propagation not in ("mean", "random"):
            raise ValueError(f"propagation must be 'mean' or 'random', got {propagation!r}")
        self._config = {
            "obs_dim": obs_dim,
            "action_dim": action_dim,
            "num_cells": num_cells,
            "depth": depth,
            "activation": _activation_name(activation),
            "ensemble_size": ensemble_size,
            "propagation": propagation,
            "obs_key": obs_key,
            "action_key": action_key,
            "out_key": out_key,
            "std_key": std_key,
        }
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.ensemble_size = ensemble_size
        self.propagation = propagation
        self.obs_key, self.action_key = obs_key, action_key
        self.out_key, self.std_key = out_key, std_key
        self.in_keys = [obs_key, action_key]
        self.out_keys = [out_key, std_key]
        # an input constant in the data (the itch force when exploration never touched the itch) keeps its
        # own scale, so a new value of it is not blown up by a near-zero std; a constant target keeps
        # min_std (the model then predicts that the feature does not change, as the data says)
        self.input_normalizer = Normalizer(obs_dim + action_dim, constant_std=1.0)
        self.target_normalizer = Normalizer(obs_dim)
        self.net = MLPEnsemble(
            obs_dim + action_dim,
            obs_dim,
            num_members=ensemble_size,
            num_cells=num_cells,
            depth=depth,
            activation=activation,
        )

    # ------------------------------------------------------------------ data
    @torch.no_grad()
    def fit_normalizer(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> None:
        """Fit the z-score statistics of the inputs ``(s, a)`` and the targets ``s' - s``.

        Args:
            obs: observations ``[N, obs_dim]`` (any leading dims).
            action: actions ``[N, action_dim]``.
            next_obs: next observations ``[N, obs_dim]``.
        """
        obs, action = self._check_inputs(obs, action)
        check_features(next_obs, self.out_key, self.obs_dim)
        if next_obs.shape != obs.shape:
            raise ValueError(
                f"{self.out_key!r} shape {tuple(next_obs.shape)} differs from {self.obs_key!r} shape {tuple(obs.shape)}"
            )
        self.input_normalizer.fit(torch.cat([obs, action], -1))
        self.target_normalizer.fit(next_obs - obs)

    def _check_inputs(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_features(obs, self.obs_key, self.obs_dim)
        check_features(action, self.action_key, self.action_dim)
        if obs.shape[:-1] != action.shape[:-1]:
            try:
                shape = torch.broadcast_shapes(obs.shape[:-1], action.shape[:-1])
            except RuntimeError:
                raise ValueError(
                    f"batch shapes of {self.obs_key!r} {tuple(obs.shape)} and {self.action_key!r} "
                    f"{tuple(action.shape)} do not broadcast"
                ) from None
            obs = obs.expand(*shape, self.obs_dim)
            action = action.expand(*shape, self.action_dim)
        return obs, action

    # ------------------------------------------------------------- predict
    def normalized_inputs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The z-scored ``cat(s, a)`` the members see (fp32 for fp32 inputs)."""
        x = torch.cat([obs, action.to(obs.dtype)], -1)
        return self.input_normalizer.normalize(x)

    def normalized_delta(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Every member's z-scored Δ prediction, ``[E, ..., obs_dim]`` (used by the loss)."""
        obs, action = self._check_inputs(obs, action)
        return self.net(self.normalized_inputs(obs, action))

    def predict(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predict the next observation and the ensemble std (the planner's hot path).

        Safe under ``torch.autocast("cpu", dtype=torch.bfloat16)``; the outputs
        have ``obs``'s dtype.

        Args:
            obs: observations ``[..., obs_dim]``.
            action: actions ``[..., action_dim]`` (broadcast against ``obs``).
            generator: the generator used by ``propagation="random"``.

        Returns:
            ``(next_obs, std)``, both ``[..., obs_dim]``.
        """
        obs, action = self._check_inputs(obs, action)
        delta_n = self.net(self.normalized_inputs(obs, action))  # [E, ..., D]
        delta = self.target_normalizer.denormalize(delta_n.to(obs.dtype))
        members = obs.unsqueeze(0) + delta  # [E, ..., D]
        if self.ensemble_size == 1:
            return members[0], torch.zeros_like(obs)
        std = members.std(0, unbiased=False)
        if self.propagation == "mean":
            nxt = members.mean(0)
        else:
            batch_shape = obs.shape[:-1]
            idx = torch.randint(self.ensemble_size, batch_shape, generator=generator, device=obs.device)
            idx = idx.unsqueeze(0).unsqueeze(-1).expand(1, *batch_shape, self.obs_dim)
            nxt = members.gather(0, idx).squeeze(0)
        return nxt, std

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``out_key`` and ``std_key`` into ``tensordict`` (see the class docstring)."""
        obs = tensordict.get(self.obs_key, None)
        action = tensordict.get(self.action_key, None)
        for key, value in ((self.obs_key, obs), (self.action_key, action)):
            if value is None:
                raise KeyError(f"DynamicsModel needs key {key!r} in the input tensordict")
        nxt, std = self.predict(obs, action)
        tensordict.set(self.out_key, nxt)
        tensordict.set(self.std_key, std)
        return tensordict

    # ----------------------------------------------------------- save/load
    @classmethod
    def load(cls, path: str | os.PathLike) -> DynamicsModel:
        """Rebuild a model saved by :meth:`save` (``torch.load(..., weights_only=True)``)."""
        cfg, ckpt = read_model_checkpoint(cls, path, ("obs_key", "action_key", "out_key", "std_key"))
        model = cls(**cfg)
        model.load_state_dict(ckpt["state_dict"])
        return model


