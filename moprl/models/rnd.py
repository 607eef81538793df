"""The RND exploration bonus ĝ(s), built on TorchRL's RND parts.

The networks and the running statistics are TorchRL's: a
:class:`torchrl.envs.transforms.RNDTransform` holds the frozen random *target*
and the trainable *predictor* (two :class:`torchrl.modules.MLP`) and its
:class:`~torchrl.envs.transforms.rnd.RunningMeanStd` statistics of the
observations and of the raw bonus; :class:`torchrl.objectives.RNDLoss`
(sharing the same networks and observation statistics) trains the predictor.
The same ``transform`` can be appended to a real env (``TransformedEnv``) for
an RND-SAC explorer.

The bonus of a state is the predictor's squared error on the normalised
(clipped) observation, divided by the running std of that error and clipped
at ``reward_clip`` — the computation of ``RNDTransform._step``, except that
:meth:`RNDBonus.forward` and :meth:`RNDBonus.bonus` **never** change the
statistics; only :meth:`RNDBonus.update` does. Planning calls it under
``.eval()``.

Examples:
    >>> import torch
    >>> from moprl.models import RNDBonus
    >>> _ = torch.manual_seed(0)
    >>> rnd = RNDBonus(obs_dim=2, num_cells=32, out_dim=16)
    >>> metrics = rnd.update(torch.randn(256, 2) * 0.1, num_steps=5)
    >>> sorted(metrics)
    ['rnd/bonus_raw_mean', 'rnd/bonus_std', 'rnd/loss']
    >>> rnd.eval().bonus(torch.zeros(7, 2)).shape
    torch.Size([7])
"""

from __future__ import annotations

import os
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.transforms import RNDTransform
from torchrl.modules import MLP
from torchrl.objectives import RNDLoss

from moprl import keys
from moprl.models.checkpointing import _activation_name, read_model_checkpoint, save_model_checkpoint
from moprl.models.dynamics import check_positive_int
from moprl.models.normalizer import check_features, check_finite_rows

__all__ = ["RNDBonus"]


class RNDBonus(TensorDictModuleBase):
    """Random-network-distillation bonus normalised by its running std.

    ``forward(td)`` reads ``obs_key`` ``[..., obs_dim]`` and writes ``out_key``
    ``[..., 1]``.

    Args:
        obs_dim: observation size.
        num_cells: hidden width of the target and predictor MLPs.
        depth: hidden layers of both MLPs.
        out_dim: embedding size.
        lr: Adam learning rate of the predictor.
        obs_key: key of the observation.
        out_key: key written with the bonus.
        activation: hidden activation class of both MLPs.
        normalize_obs: z-score observations with running statistics before the networks.
        obs_clip: clip of the normalised observations (sigmas).
        reward_clip: clip of the normalised bonus.
        update_fraction: fraction of each batch that trains the predictor
            (``RNDLoss``'s random mask uses the global generator when < 1).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> rnd = RNDBonus(2, num_cells=16, out_dim=8).eval()
        >>> td = TensorDict({keys.OBS: torch.zeros(3, 4, 2)}, [3, 4])
        >>> rnd(td)[keys.RND_BONUS].shape
        torch.Size([3, 4, 1])
    """

    def __init__(
        self,
        obs_dim: int,
        num_cells: int = 128,
        depth: int = 2,
        out_dim: int = 64,
        lr: float = 1e-4,
        obs_key: NestedKey = keys.OBS,
        out_key: NestedKey = keys.RND_BONUS,
        *,
        activation: type[nn.Module] = nn.LeakyReLU,
        normalize_obs: bool = True,
        obs_clip: float = 5.0,
        reward_clip: float = 5.0,
        update_fraction: float = 1.0,
    ) -> None:
        super().__init__()
        check_positive_int(obs_dim, "obs_dim")
        check_positive_int(num_cells, "num_cells")
        check_positive_int(depth, "depth")
        check_positive_int(out_dim, "out_dim")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        if not obs_clip > 0:
            raise ValueError(f"obs_clip must be > 0, got {obs_clip}")
        if not reward_clip > 0:
            raise ValueError(f"reward_clip must be > 0, got {reward_clip}")
        if not 0.0 < update_fraction <= 1.0:
            raise ValueError(f"update_fraction must be in (0, 1], got {update_fraction}")
        self._config = {
            "obs_dim": obs_dim,
            "num_cells": num_cells,
            "depth": depth,
            "out_dim": out_dim,
            "lr": lr,
            "obs_key": obs_key,
            "out_key": out_key,
            "activation": _activation_name(activation),
            "normalize_obs": normalize_obs,
            "obs_clip": obs_clip,
            "reward_clip": reward_clip,
            "update_fraction": update_fraction,
        }
        self.obs_dim = obs_dim
        self.obs_key, self.out_key = obs_key, out_key
        self.in_keys = [obs_key]
        self.out_keys = [out_key]

        def mlp() -> MLP:
            return MLP(
                in_features=obs_dim,
                out_features=out_dim,
                depth=depth,
                num_cells=num_cells,
                activation_class=activation,
            )

        target, predictor = mlp(), mlp()
        self.transform = RNDTransform(
            target,
            predictor,
            in_keys=[obs_key],
            out_keys=[out_key],
            normalize_obs=normalize_obs,
            normalize_reward=True,
            obs_clip=obs_clip,
            reward_clip=reward_clip,
        )
        # create the running statistics now (the transform makes them lazily on
        # its first step) so that they exist before any update and in state_dict
        self.transform._maybe_init_rms(torch.zeros(obs_dim))
        loss = RNDLoss(
            predictor,
            target,
            obs_rms=self.transform.obs_rms,
            obs_clip=obs_clip,
            update_fraction=update_fraction,
        )
        loss.set_keys(observation=obs_key)
        # not registered as a submodule: its networks already live in ``transform``
        object.__setattr__(self, "_loss", loss)
        self.optimizer = torch.optim.Adam(predictor.parameters(), lr=lr)

    @property
    def loss_module(self) -> RNDLoss:
        """The :class:`torchrl.objectives.RNDLoss` that trains the predictor."""
        return self._loss

    @property
    def obs_rms(self):
        """Running observation statistics (``None`` when ``normalize_obs=False``)."""
        return self.transform.obs_rms

    @property
    def reward_rms(self):
        """Running statistics of the raw bonus."""
        return self.transform.reward_rms

    def _raw(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float()
        if self.obs_rms is not None:
            x = self.obs_rms.normalize(x).clamp(-self.transform.obs_clip, self.transform.obs_clip)
        target = self.transform.target_network(x)
        pred = self.transform.predictor_network(x)
        return (pred.float() - target.float()).pow(2).mean(-1)

    @torch.no_grad()
    def bonus(self, obs: torch.Tensor) -> torch.Tensor:
        """The normalised bonus of each state, ``[..., obs_dim]`` -> ``[...]``.

        Never changes the statistics. Returns ``obs``'s dtype.
        """
        check_features(obs, self.obs_key, self.obs_dim)
        raw = self._raw(obs)
        std = self.reward_rms.var.clamp_min(1e-8).sqrt()
        return (raw / std).clamp(max=self.transform.reward_clip).to(obs.dtype)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``out_key`` ``[..., 1]`` into ``tensordict``."""
        obs = tensordict.get(self.obs_key, None)
        if obs is None:
            raise KeyError(f"RNDBonus needs key {self.obs_key!r} in the input tensordict")
        tensordict.set(self.out_key, self.bonus(obs).unsqueeze(-1))
        return tensordict

    def update(
        self,
        obs: torch.Tensor,
        num_steps: int = 1,
        batch_size: int | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, float]:
        """Train the predictor on visited states and update the running statistics.

        The observation statistics are updated once with all of ``obs``; then
        ``num_steps`` Adam steps of :class:`~torchrl.objectives.RNDLoss` on
        batches of ``batch_size`` rows (all rows when ``None``); then the
        bonus statistics with the raw bonus of ``obs``.

        Args:
            obs: visited states ``[..., obs_dim]`` (leading dims pooled).
            num_steps: predictor steps.
            batch_size: rows per step, sampled with replacement; ``None`` uses all rows.
            generator: the generator for the batch indices.

        Returns:
            ``rnd/loss`` (last step), ``rnd/bonus_raw_mean`` and ``rnd/bonus_std``.
        """
        check_features(obs, self.obs_key, self.obs_dim)
        check_positive_int(num_steps, "num_steps")
        if batch_size is not None:
            check_positive_int(batch_size, "batch_size")
        flat = obs.detach().reshape(-1, self.obs_dim).float()
        if flat.shape[0] == 0:
            raise ValueError(f"{self.obs_key!r} holds no states to update on")
        check_finite_rows(**{str(self.obs_key): flat})
        if self.obs_rms is not None:
            self.obs_rms.update(flat)
        n = flat.shape[0]
        loss_value = float("nan")
        predictor = self.transform.predictor_network
        was_training = predictor.training
        predictor.train()
        for _ in range(num_steps):
            if batch_size is None:
                batch = flat
            else:
                idx = torch.randint(n, (batch_size,), generator=generator, device=flat.device)
                batch = flat[idx]
            td = TensorDict({self.obs_key: batch}, batch_size=[batch.shape[0]])
            loss = self._loss(td)["loss_predictor"]
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            loss_value = float(loss.detach())
        predictor.train(was_training)
        with torch.no_grad():
            raw = self._raw(flat)
        self.reward_rms.update(raw)
        return {
            "rnd/loss": loss_value,
            "rnd/bonus_raw_mean": float(raw.mean()),
            "rnd/bonus_std": float(self.reward_rms.var.clamp_min(1e-8).sqrt()),
        }

    # ----------------------------------------------------------- save/load
    @property
    def config(self) -> dict[str, Any]:
        """The constructor arguments (plain values), as saved in checkpoints."""
        return dict(self._config)

    def save(self, path: str | os.PathLike) -> None:
        """Save config, networks, running statistics and the optimiser atomically."""
        save_model_checkpoint(self, path, optimizer=self.optimizer.state_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> RNDBonus:
        """Rebuild a bonus saved by :meth:`save` (``torch.load(..., weights_only=True)``)."""
        cfg, ckpt = read_model_checkpoint(cls, path, ("obs_key", "out_key"))
        obs_dim = cfg.pop("obs_dim")
        model = cls(obs_dim, **cfg)
        model.load_state_dict(ckpt["state_dict"])
        model.optimizer.load_state_dict(ckpt["optimizer"])
        return model
