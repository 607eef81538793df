"""The exploration function of the config (random actions or RND-SAC), which the itch and Hopper
configs switch to RND-SAC. What differs between domains is asked of the domain object
(:func:`moprl_recipes.factories.make_domain`)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, OmegaConf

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
