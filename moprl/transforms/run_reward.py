"""A saved run's reward ensemble, read back from its checkpoint: :func:`load_run_reward`.

A MoP-RL run folder (what ``python -m moprl_recipes.mop_rl`` writes) keeps its
checkpoints under ``checkpoints/`` (see :mod:`moprl.algorithms.checkpoint`):
each ``ckpt-*/state.pt`` is a plain dict whose ``"reward_model"`` entry is the
reward ensemble's ``state_dict()``. :func:`load_run_reward` finds the newest
checkpoint that loads (``torch.load(..., weights_only=True)``), and loads those
weights into an ensemble:

* the one you pass (built with the run's reward settings: its ``config.yaml``
  ``reward.*`` and ``domain.obs_dim`` / ``domain.action_dim``), or
* when the checkpoint also holds the ensemble's constructor arguments under
  ``"reward_model_config"`` (:attr:`RewardEnsemble.config <moprl.models.RewardEnsemble.config>`),
  one rebuilt from them.

A wrong architecture fails with the checkpoint's architecture in the message,
read from the weights' shapes (:func:`checkpoint_architecture`).

Examples:
    >>> import tempfile, torch
    >>> from moprl.algorithms import CheckpointDir
    >>> from moprl.models import RewardEnsemble
    >>> trained = RewardEnsemble(2, num_cells=16, depth=2)
    >>> with tempfile.TemporaryDirectory() as run:
    ...     _ = CheckpointDir(f"{run}/checkpoints").save(3, {"reward_model": trained.state_dict()})
    ...     reward = load_run_reward(run, RewardEnsemble(2, num_cells=16, depth=2))
    >>> x = torch.randn(5, 2)
    >>> torch.equal(reward.members(x), trained.members(x))
    True
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from moprl.algorithms.checkpoint import CheckpointDir
from moprl.models.checkpointing import _activation_from_name
from moprl.models.reward import RewardEnsemble

__all__ = ["checkpoint_architecture", "load_run_reward", "read_run_state"]

_MEMBER_LAYER = re.compile(r"^net\.members\.(\d+)\.(\d+)\.weight$")
_KEY_ARGS = ("obs_key", "action_key", "out_key", "members_key")


def read_run_state(path: str | os.PathLike) -> tuple[dict[str, Any], Path]:
    """The newest checkpoint of a run that loads, and where it is.

    Args:
        path: a run folder (holding ``checkpoints/``), its ``checkpoints`` folder, or one ``ckpt-*`` folder.

    Returns:
        ``(state, checkpoint folder)``.

    Raises:
        FileNotFoundError: ``path`` does not exist or holds no checkpoint.
        moprl.algorithms.checkpoint.NoValidCheckpointError: checkpoints exist, but none loads.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"no run folder at {path}")
    if (path / "state.pt").is_file():
        return torch.load(path / "state.pt", weights_only=True, map_location="cpu"), path
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    state, where = CheckpointDir(root).load_latest()
    if state is None:
        raise FileNotFoundError(
            f"no checkpoint in {path}: a MoP-RL run folder holds checkpoints/ckpt-*/state.pt, written as the run "
            "goes (a run stopped before its first checkpoint has none)"
        )
    return state, where


def checkpoint_architecture(state_dict: Mapping[str, torch.Tensor]) -> dict[str, int]:
    """A reward ensemble's sizes, read from its ``state_dict()``'s shapes.

    The activation and the split of the input into observation and action are not in the weights.

    Args:
        state_dict: a :class:`~moprl.models.RewardEnsemble`'s ``state_dict()``.

    Returns:
        ``num_members``, ``depth``, ``num_cells``, ``step_features`` (observation + action size) and
        ``frame_stack``.

    Raises:
        ValueError: it is not a reward ensemble's state.

    Examples:
        >>> from moprl.models import RewardEnsemble
        >>> checkpoint_architecture(RewardEnsemble(3, action_dim=1, num_members=2, num_cells=8, depth=2).state_dict())
        {'num_members': 2, 'depth': 2, 'num_cells': 8, 'step_features': 4, 'frame_stack': 1}
    """
    layers: dict[int, list[int]] = {}
    for name in state_dict:
        m = _MEMBER_LAYER.match(name)
        if m:
            layers.setdefault(int(m.group(1)), []).append(int(m.group(2)))
    mean = state_dict.get("input_normalizer.mean")
    if not layers or 0 not in layers or mean is None:
        raise ValueError("not a RewardEnsemble state_dict (no net.members.* weights or input normaliser)")
    first = state_dict[f"net.members.0.{min(layers[0])}.weight"]
    step = int(mean.shape[-1])
    return {
        "num_members": len(layers),
        "depth": len(layers[0]) - 1,
        "num_cells": int(first.shape[0]),
        "step_features": step,
        "frame_stack": int(first.shape[1]) // step,
    }


def _from_config(config: Mapping[str, Any]) -> RewardEnsemble:
    cfg = dict(config)
    cfg["activation"] = _activation_from_name(cfg["activation"])
    for k in _KEY_ARGS:
        if k in cfg and not isinstance(cfg[k], str):
            cfg[k] = tuple(cfg[k])
    return RewardEnsemble(**cfg)


def _describe(arch: Mapping[str, int]) -> str:
    return (f"{arch['num_members']} members, {arch['depth']} hidden layers of {arch['num_cells']} cells, "
            f"{arch['step_features']} input features per step (observation + action), "
            f"frame_stack={arch['frame_stack']}")


def load_run_reward(path: str | os.PathLike, reward_model: RewardEnsemble | None = None) -> RewardEnsemble:
    """The reward ensemble of a run's newest checkpoint, in eval mode.

    Args:
        path: a run folder, its ``checkpoints`` folder, or one ``ckpt-*`` folder (see :func:`read_run_state`).
        reward_model: an ensemble with the run's architecture to load the weights into; ``None`` rebuilds
            one from the checkpoint's ``"reward_model_config"`` (when it holds one).

    Returns:
        ``reward_model`` (or the rebuilt ensemble) holding the run's weights and input statistics.

    Raises:
        FileNotFoundError: ``path`` holds no checkpoint.
        ValueError: the checkpoint holds no reward ensemble, ``reward_model`` has another architecture, or
            ``reward_model`` is ``None`` and the checkpoint does not say how to build one.
    """
    if reward_model is not None and not isinstance(reward_model, RewardEnsemble):
        raise ValueError(f"reward_model must be a RewardEnsemble or None, got {type(reward_model).__name__}")
    state, where = read_run_state(path)
    weights = state.get("reward_model") if isinstance(state, Mapping) else None
    if not isinstance(weights, Mapping):
        raise ValueError(f"the checkpoint {where} holds no 'reward_model' entry: not a MoP-RL checkpoint")
    arch = checkpoint_architecture(weights)
    if reward_model is None:
        config = state.get("reward_model_config")
        if not isinstance(config, Mapping):
            raise ValueError(
                f"the checkpoint {where} holds the reward's weights ({_describe(arch)}) but not its constructor "
                "arguments: build the RewardEnsemble the run used (its config.yaml's reward.* and "
                "domain.obs_dim / domain.action_dim) and pass it as reward_model"
            )
        reward_model = _from_config(config)
    try:
        reward_model.load_state_dict(weights)
    except RuntimeError as err:
        raise ValueError(
            f"the checkpoint {where} holds a reward with {_describe(arch)}; the reward_model given has "
            f"{_describe(checkpoint_architecture(reward_model.state_dict()))}"
        ) from err
    return reward_model.eval()
