"""Factories shared by the recipes: config in, moprl objects out.

Library constructors take plain arguments; this module is the only place that
reads the hydra config. Each factory is small and does one thing.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.utils import NestedKey
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

from moprl import keys
from moprl_recipes.checks import ConfigError  # noqa: F401 (re-exported: the recipes raise F.ConfigError)
from moprl_recipes.domain_config import (  # noqa: F401 (re-exported: the recipes' factories in one place)
    check_domain,
    env_seed_base,
    env_seed_for,
    eval_env_fn,
    eval_metric,
    eval_planner_config,
    make_demonstrator,
    make_domain,
    make_env_fn,
    make_seeded_env,
    plans_to_episode_end,
)
from moprl_recipes.validation import (  # noqa: F401 (re-exported, as the recipes call F.validate_mop_rl)
    ACTIVATIONS,
    validate_collector,
    validate_common,
    validate_mop_rl,
    validate_web_labeler,
)


def transitions_capacity(cfg: DictConfig) -> int:
    """Rows of the MoP-RL transitions buffer: the exploration data plus every training episode of every worker."""
    return (cfg.exploration.num_trajectories + cfg.train.num_episodes * cfg.collector.num_workers) * cfg.domain.episode_length


def candidates_capacity(cfg: DictConfig) -> int:
    """Items of the MoP-RL candidates buffer: every kept trajectory of every training episode and worker."""
    t = cfg.train
    starts = cfg.collector.num_workers * t.keep_steps + (OmegaConf.select(cfg, "query.model_starts") or 0)
    return max(1, t.num_episodes) * starts * t.m_keep * cfg.planner.iterations


def make_transitions_buffer(capacity: int, scratch_dir: str | os.PathLike | None = None) -> TensorDictReplayBuffer:
    """A memmap-backed buffer of real transitions."""
    storage = LazyMemmapStorage(capacity, scratch_dir=scratch_dir) if scratch_dir else LazyMemmapStorage(capacity)
    return TensorDictReplayBuffer(storage=storage)


def make_candidates_buffer(capacity: int) -> TensorDictReplayBuffer:
    """The buffer of candidate items (bounded: m_keep x iterations per episode)."""
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity))


# ----------------------------------------------------------------- collector
def make_collector_settings(cfg: DictConfig) -> dict[str, Any]:
    """The collector part of :class:`~moprl.algorithms.MoPRL`'s arguments.

    Returns:
        ``backend``, ``num_workers``, ``sync`` and ``collector_options`` (the
        Ray or torch.distributed options of
        :func:`~moprl.collectors.distributed.make_planning_collector`).
    """
    c = cfg.collector
    options: dict[str, Any] = {}
    if c.backend == "distributed":
        options = {"launcher": c.launcher, "tcp_port": c.tcp_port,
                   "slurm_kwargs": OmegaConf.to_container(c.slurm, resolve=True) or None}
    elif c.backend == "ray":
        r = c.ray
        init: dict[str, Any] = {"address": r.address} if r.address else {"num_cpus": int(r.num_cpus)}
        options = {
            "ray_init_config": init,
            "ray_remote_config": {"num_cpus": r.worker_cpus, "num_gpus": r.worker_gpus,
                                  "memory": int(r.worker_memory_gb * (1 << 30))},
        }
    return {"backend": c.backend, "num_workers": int(c.num_workers), "sync": bool(c.sync),
            "collector_options": options}


def make_collector(cfg: DictConfig, make_env, planner, candidates, transitions, *, seed: int = 0,
                   env_seed: int = 0, generator: torch.Generator | None = None):
    """A planning collector for the configured backend (one episode per worker and batch)."""
    from moprl.collectors.distributed import make_planning_collector

    s = make_collector_settings(cfg)
    return make_planning_collector(
        s["backend"], make_env, planner, candidates=candidates, transitions=transitions,
        episode_length=cfg.domain.episode_length, m_keep=cfg.train.m_keep, keep_steps=cfg.train.keep_steps,
        num_workers=s["num_workers"],
        sync=s["sync"], seed=seed, env_seed=env_seed, generator=generator, **s["collector_options"],
    )


# -------------------------------------------------------------------- models
def make_dynamics(cfg: DictConfig):
    from moprl.models import DynamicsModel

    d = cfg.dynamics
    return DynamicsModel(
        cfg.domain.obs_dim,
        cfg.domain.action_dim,
        num_cells=d.num_cells,
        depth=d.depth,
        activation=ACTIVATIONS[d.activation],
        ensemble_size=d.ensemble_size,
        propagation=d.propagation,
    )


def make_refit_trainer(cfg: DictConfig, model, generator: torch.Generator, lr_divisor: float = 1.0):
    """The trainer of the online dynamics refits: :func:`make_dynamics_trainer` with the run's
    ``train.dynamics_refit_*`` options (``from_scratch``, ``val_horizon``, ``lr``, null: ``dynamics.lr``),
    the learning rate divided by ``lr_divisor`` (a diagnostic's variant; 1 in the recipe)."""
    lr = OmegaConf.select(cfg, "train.dynamics_refit_lr", default=None)
    return make_dynamics_trainer(
        cfg, model, generator,
        restart=bool(OmegaConf.select(cfg, "train.dynamics_refit_from_scratch", default=False)),
        val_horizon=OmegaConf.select(cfg, "train.dynamics_refit_val_horizon", default=None),
        lr=float(cfg.dynamics.lr if lr is None else lr) / lr_divisor)


def make_dynamics_trainer(cfg: DictConfig, model, generator: torch.Generator, progress=None,
                          restart: bool = False, val_horizon: int | None = None, lr: float | None = None):
    """The :class:`~moprl.models.DynamicsTrainer` of ``cfg.dynamics`` (``restart``, ``val_horizon`` and
    ``lr``, ``None``: ``dynamics.lr``: options of the online refits, see :func:`make_refit_trainer`)."""
    from moprl.models import DynamicsTrainer

    d = cfg.dynamics
    return DynamicsTrainer(
        model,
        lr=d.lr if lr is None else lr,
        weight_decay=d.weight_decay,
        epochs=d.epochs,
        batch_size=d.batch_size,
        val_fraction=d.val_fraction,
        patience=d.patience,
        generator=generator,
        progress=progress,
        restart=restart,
        val_horizon=val_horizon,
    )


def make_reward(cfg: DictConfig, cls: type | None = None):
    """The reward ensemble of ``cfg.reward`` (``cls``: a :class:`~moprl.models.RewardEnsemble` subclass,
    e.g. PEBBLE's ``TanhRewardEnsemble``; default the plain ensemble)."""
    from moprl.models import RewardEnsemble

    r = cfg.reward
    return (cls or RewardEnsemble)(
        cfg.domain.obs_dim,
        cfg.domain.action_dim if r.use_action else None,
        num_members=r.num_members,
        num_cells=r.num_cells,
        depth=r.depth,
        activation=ACTIVATIONS[r.activation],
    )


def fit_reward_inputs(cfg: DictConfig, reward, transitions) -> None:
    """With ``reward.normalize_inputs``, z-scores ``reward``'s inputs on ``transitions`` (a TensorDict of
    the exploration data: next observations, and actions when the reward reads them); else nothing."""
    if OmegaConf.select(cfg, "reward.normalize_inputs", default=False):
        reward.fit_input_normalizer(
            transitions.get(keys.NEXT_OBS), transitions.get(keys.ACTION) if reward.uses_action else None
        )


def make_reward_trainer(cfg: DictConfig, reward, generator: torch.Generator):
    from moprl.preferences.trainer import RewardTrainer

    r = cfg.reward
    return RewardTrainer(
        reward,
        lr=r.lr,
        batch_size=r.batch_size,
        epochs=r.epochs,
        l2_penalty=r.l2_penalty,
        weight_decay=r.weight_decay,
        generator=generator,
        label_noise=r.get("label_noise") or 0.0,
        bootstrap=r.get("bootstrap") is not False,  # null (absent): bootstrap resamples
    )


def make_rnd(cfg: DictConfig):
    from moprl.models import RNDBonus

    r = cfg.reward.rnd
    if r.weight == 0:
        return None
    return RNDBonus(cfg.domain.obs_dim, num_cells=r.num_cells, depth=r.depth, out_dim=r.out_dim, lr=r.lr)


def make_model_env(cfg: DictConfig, dynamics, reward, rnd, action_spec):
    from moprl.envs.model_env import LearnedModelEnv

    return LearnedModelEnv(
        dynamics,
        reward,
        action_spec=action_spec,
        rnd=rnd,
        rnd_weight=cfg.reward.rnd.weight if rnd is not None else 0.0,
    )


def make_planner(cfg: DictConfig, model_env, generator: torch.Generator):
    from moprl.planning import CEMPlanner

    p = cfg.planner
    # the iCEM options (conf/planner/icem.yaml) are off when a config lacks them (cem.yaml, older runs)
    return CEMPlanner(
        model_env,
        p.horizon,
        p.iterations,
        p.population,
        p.elites,
        warm_start=p.warm_start,
        min_std=p.min_std,
        momentum=p.momentum,
        init_std=p.init_std,
        dtype=p.dtype,
        generator=generator,
        episode_length=int(cfg.domain.episode_length) if plans_to_episode_end(cfg) else None,
        noise_beta=float(p.get("noise_beta", 0.0)),
        keep_elites=float(p.get("keep_elites", 0.0)),
        population_decay=float(p.get("population_decay", 1.0)),
        min_population=p.get("min_population", None),
        return_best=bool(p.get("return_best", False)),
        record_population=p.get("record_population", None),
        record_elites=p.get("record_elites", None),
    )


def make_eval_planner(cfg: DictConfig, model_env) -> dict[str, Any]:
    """The keyword arguments of :meth:`moprl.algorithms.MoPRL.evaluate` for ``eval.planner``: ``planner``, a
    planner on the same ``model_env`` (so it plans on the current reward and dynamics), and ``make_env``,
    the envs it needs; ``{}`` when ``eval.planner`` is empty (the training planner evaluates). Its
    generator is reseeded by every evaluation."""
    ecfg = eval_planner_config(cfg)
    if ecfg is cfg:
        return {}
    return {"planner": make_planner(ecfg, model_env, torch.Generator()), "make_env": eval_env_fn(cfg)}


# --------------------------------------------------------------- preferences
def make_query_selector(cfg: DictConfig, reward, generator: torch.Generator, obs_key: NestedKey = keys.OBS):
    """The query selector of ``cfg.query``; ``obs_key``: what the reward reads in the candidates."""
    from moprl.preferences.query import QuerySelector

    return QuerySelector(
        reward,
        obs_key=obs_key,
        strategy=cfg.query.strategy,
        pool_size=cfg.query.pool_size,
        num_queries=max(1, cfg.train.queries_per_episode),
        generator=generator,
    )


def make_model_starts(cfg: DictConfig, planner, generator: torch.Generator):
    """``query.model_starts``' :class:`~moprl.collectors.model_starts.ModelStartCandidates` (``None``: off)."""
    from moprl.collectors.model_starts import ModelStartCandidates

    n = OmegaConf.select(cfg, "query.model_starts")
    if not n:
        return None
    return ModelStartCandidates(planner, n, cfg.train.m_keep, generator=generator,
                                draw=OmegaConf.select(cfg, "query.model_start_draw") or "spread",
                                num_queries=OmegaConf.select(cfg, "query.model_start_queries"))


def make_labeler(cfg: DictConfig, generator: torch.Generator, run_dir: str | os.PathLike | None = None,
                 dataset=None):
    """The labeler: synthetic (the domain's ground truth), or ``labeler=web``: a person's, through the
    run's query queue (``<run_dir>/labeling``, answers written to ``dataset``)."""
    from moprl.preferences.labelers import SyntheticLabeler

    lab = cfg.labeler
    if lab.kind == "web":
        from moprl.labeling import QueryQueue, WebLabeler, run_tag

        queue = QueryQueue(Path(run_dir) / "labeling", dataset, run=run_tag(Path(run_dir).name))
        return WebLabeler(queue, timeout_s=lab.timeout_s)
    return SyntheticLabeler(
        make_domain(cfg).reward_fn,
        mode=lab.mode,
        threshold=lab.threshold,
        beta=float(lab.beta),
        eps_mistake=lab.eps_mistake,
        gamma=lab.gamma,
        generator=generator,
    )


def make_labeling_server(cfg: DictConfig, labeler, domain, run_dir: str | os.PathLike):
    """The labeling page's server for a :class:`~moprl.labeling.WebLabeler` (not started); the token is kept
    in ``<run_dir>/labeling/token``, so a page opened before a restart keeps working."""
    from moprl.labeling import LabelingServer, QueryRenderer, load_or_create_token

    lab = cfg.labeler
    token = load_or_create_token(Path(run_dir) / "labeling" / "token") if lab.token else None
    return LabelingServer(labeler.queue, QueryRenderer(domain, frame_size=lab.frame_size), host=lab.host,
                          port=int(lab.port), token=token, title=f"moprl labeling: {cfg.domain.name}")


def make_dataset(run_dir: str | os.PathLike, horizon: int):
    from moprl.preferences.dataset import PreferenceDataset

    return PreferenceDataset(Path(run_dir) / "preferences", horizon=horizon)


# ------------------------------------------------------------------- logging
def make_logger(cfg: DictConfig, run_dir: str | os.PathLike, exp_name: str):
    """A torchrl logger (wandb offline by default), or ``None``."""
    from torchrl.record.loggers import get_logger

    backend = cfg.logger.backend
    if not backend:
        return None
    log_dir = str(Path(run_dir) / "logs")
    if backend == "wandb":
        return get_logger(
            "wandb",
            logger_name=log_dir,
            experiment_name=exp_name,
            wandb_kwargs={
                "mode": cfg.logger.mode,
                "project": cfg.logger.project,
                "config": OmegaConf.to_container(cfg, resolve=True),
                "save_code": True,
            },
        )
    return get_logger(backend, logger_name=log_dir, experiment_name=exp_name)


def log_metrics(logger, metrics: dict[str, float], step: int) -> None:
    if logger is None:
        return
    for k, v in metrics.items():
        if isinstance(v, (int, float)) and math.isfinite(v):
            logger.log_scalar(k, float(v), step=step)
