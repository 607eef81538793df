"""The exploration function of the config (random actions, RND-SAC, or CEM on the RND bonus in a learned
model), which the itch and Hopper configs switch to RND-SAC. What differs between domains is asked of the domain object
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
    if cfg.exploration.method == "model_rnd":
        return functools.partial(_collect_model_rnd, cfg)
    kwargs = {k: OmegaConf.select(cfg, f"exploration.{k}") for k in RND_SAC_KEYS}
    return functools.partial(collect_rnd_sac, **kwargs)


def _collect_model_rnd(cfg: DictConfig, env, num_trajectories: int, **kwargs: Any):
    """:func:`moprl.pretrain.model_exploration.collect_model_rnd` with the explorer's parts built from ``cfg``
    (its dynamics from the ``dynamics`` group, its RND from ``reward.rnd``'s networks), seeded from ``seed``."""
    import torch

    from moprl.models import RNDBonus
    from moprl.pretrain.model_exploration import collect_model_rnd, novelty_planner
    from moprl_recipes import factories as F

    e, r = cfg.exploration, cfg.reward.rnd
    seed = int(kwargs.get("seed") or 0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed + 3_000_000)
        dynamics = F.make_dynamics(cfg)
        rnd = RNDBonus(cfg.domain.obs_dim, num_cells=r.num_cells, depth=r.depth, out_dim=r.out_dim, lr=r.lr)
    trainer = F.make_dynamics_trainer(cfg, dynamics, torch.Generator().manual_seed(seed + 3_000_001))
    planner = novelty_planner(dynamics, rnd, F.make_domain(cfg).action_spec(), horizon=e.horizon,
                              iterations=e.iterations, population=e.population, elites=e.elites,
                              generator=torch.Generator().manual_seed(seed + 3_000_002))
    return collect_model_rnd(env, num_trajectories, dynamics, trainer, rnd, planner,
                             random_trajectories=e.random_trajectories, refit_every=e.refit_every,
                             rnd_steps=e.rnd_steps, rnd_batch_size=e.rnd_batch_size, **kwargs)
