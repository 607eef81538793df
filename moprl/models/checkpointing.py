"""moprl's model checkpoints: a model's constructor arguments and weights in one file, read with ``weights_only=True``.

:class:`ConfigCheckpoint` gives a model its ``config`` (the constructor arguments it
keeps in ``self._config``) and ``save``; each model's ``load`` rebuilds it with
:func:`read_model_checkpoint`.

Examples:
    >>> import tempfile, torch
    >>> from moprl.models import RewardEnsemble
    >>> model = RewardEnsemble(2, num_members=2, num_cells=8, depth=1)
    >>> path = tempfile.mkdtemp() + "/reward.pt"
    >>> model.save(path)
    >>> torch.equal(RewardEnsemble.load(path).members(torch.ones(1, 2)), model.members(torch.ones(1, 2)))
    True
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import torch
from tensordict.utils import NestedKey
from torch import nn

from moprl.models.normalizer import atomic_save

__all__ = ["ConfigCheckpoint", "read_model_checkpoint", "save_model_checkpoint"]

_CHECKPOINT_FORMAT = 1



def _activation_name(activation: type[nn.Module]) -> str:
    """The name under which ``torch.nn`` exports ``activation`` (for checkpoints)."""
    name = getattr(activation, "__name__", None)
    if name is None or getattr(nn, name, None) is not activation:
        raise ValueError(
            f"activation must be a class exported by torch.nn (e.g. nn.SiLU), got {activation!r}"
        )
    return name


def _activation_from_name(name: str) -> type[nn.Module]:
    """Inverse of :func:`_activation_name`."""
    act = getattr(nn, name, None)
    if not (isinstance(act, type) and issubclass(act, nn.Module)):
        raise ValueError(f"unknown torch.nn activation {name!r} in checkpoint")
    return act


def _as_key(key: str | Sequence[str]) -> NestedKey:
    return key if isinstance(key, str) else tuple(key)


def save_model_checkpoint(module: nn.Module, path: str | os.PathLike, **extra: Any) -> None:
    """Saves ``module.config`` and ``module.state_dict()`` (plus ``extra``) atomically."""
    atomic_save(
        {
            "format": _CHECKPOINT_FORMAT,
            "class": type(module).__name__,
            "config": module.config,
            "state_dict": module.state_dict(),
            **extra,
        },
        path,
    )


def read_model_checkpoint(
    cls: type, path: str | os.PathLike, key_args: Sequence[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Loads a :func:`save_model_checkpoint` file (``weights_only=True``) for ``cls``.

    Returns:
        ``(constructor kwargs, raw checkpoint)``: the activation is turned back
        into its ``torch.nn`` class and the ``key_args`` into tensordict keys.
    """
    ckpt = torch.load(path, weights_only=True, map_location="cpu")
    if ckpt.get("class") != cls.__name__:
        raise ValueError(f"{path} holds a {ckpt.get('class')!r}, not a {cls.__name__}")
    cfg = dict(ckpt["config"])
    cfg["activation"] = _activation_from_name(cfg["activation"])
    for k in key_args:
        cfg[k] = _as_key(cfg[k])
    return cfg, ckpt


class ConfigCheckpoint:
    """A mixin for models that keep their constructor arguments in ``self._config``: ``config`` and ``save``."""

    _config: dict[str, Any]

    @property
    def config(self) -> dict[str, Any]:
        """The constructor arguments (plain values), as saved in checkpoints."""
        return dict(self._config)

    def save(self, path: str | os.PathLike) -> None:
        """Saves the config and weights atomically (temp file + ``os.replace``)."""
        save_model_checkpoint(self, path)
