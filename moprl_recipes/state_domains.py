"""Recipe helpers for the state domains (itch, Hopper): the explorer from the config, the plots
that fit each domain, and the final line of a run that has no success rule."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, OmegaConf

from moprl_recipes.factories import DOMAINS

#: The exploration config keys passed on to :func:`moprl.pretrain.exploration.collect_rnd_sac`.
RND_SAC_KEYS = ("lr", "batch_size", "gamma", "tau", "bonus_scale", "updates_per_step", "random_trajectories",
                "num_cells", "depth", "rnd_num_cells", "rnd_out_dim", "rnd_lr", "rnd_steps_per_trajectory")


def make_explorer(cfg: DictConfig) -> Callable[..., Any]:
    """The exploration function of ``cfg.exploration.method``, called as ``collect_random`` is.

    ``fn(env, num_trajectories, max_steps=..., storage_dir=..., seed=..., progress=...)``.
    """
    from moprl.pretrain.exploration import collect_random, collect_rnd_sac

    if cfg.exploration.method == "random":
        return collect_random
    kwargs = {k: OmegaConf.select(cfg, f"exploration.{k}") for k in RND_SAC_KEYS}
    return functools.partial(collect_rnd_sac, **kwargs)


def is_maze(cfg: DictConfig) -> bool:
    """Whether the domain is a maze (the maze plots apply)."""
    return OmegaConf.select(cfg, "domain.kind", default="maze") == "maze"


def has_success(cfg: DictConfig) -> bool:
    """Whether the domain has a success rule (``eval/success_rate``)."""
    dom = DOMAINS[cfg.domain.name]
    return dom.get("success") is not None or dom.get("rollout_success") is not None


def learning_curve_key(cfg: DictConfig) -> str:
    """The metric of the learning-curve plot."""
    return "eval/success_rate" if has_success(cfg) else "eval/return"
