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
from torch import nn
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

from moprl import keys
from moprl_recipes.checks import (  # ConfigError is re-exported: the recipes raise F.ConfigError
    ConfigError,  # noqa: F401
    check_bool,
    check_choice,
    check_int,
    check_num,
    require,
)
from moprl_recipes.domain_config import (  # noqa: F401 (re-exported: the recipes' factories in one place)
    check_domain,
    eval_metric,
    make_demonstrator,
    make_domain,
    make_env_fn,
    make_seeded_env,
    plans_to_episode_end,
)

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "silu": nn.SiLU,
    "swish": nn.SiLU,
    "selu": nn.SELU,
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "leaky_relu": nn.LeakyReLU,
    "elu": nn.ELU,
}


# --------------------------------------------------------------- validation
def validate_common(cfg: DictConfig, labelers: tuple[str, ...] = ("synthetic",)) -> None:
    """Checks the groups every recipe shares (domain, labeler, logger, seed); ``labelers``: the kinds the recipe runs."""
    check_int(cfg, "seed")
    check_int(cfg, "domain.episode_length", 1)
    domain = make_domain(cfg)
    check_domain(cfg, domain)
    check_choice(cfg, "labeler.kind", labelers)
    if cfg.labeler.kind == "web":
        validate_web_labeler(cfg)
    else:
        require(domain.reward_fn is not None, f"labeler: domain {cfg.domain.name!r} has no ground-truth reward, so "
                "the synthetic labeler cannot judge its pairs (a person must: labeler=web)")
        check_choice(cfg, "labeler.mode", {"skip", "tie"})
        check_num(cfg, "labeler.threshold")
        check_num(cfg, "labeler.beta", 0.0, strict=True)
        check_num(cfg, "labeler.eps_mistake")
        require(OmegaConf.select(cfg, "labeler.eps_mistake") <= 0.5, "labeler.eps_mistake must be <= 0.5")
        check_num(cfg, "labeler.gamma", 0.0, strict=True)
    check_bool(cfg, "labeler.wait", default=True)
    check_choice(cfg, "logger.backend", {"wandb", "csv", "", None})
    check_choice(cfg, "logger.mode", {"offline", "online", "disabled"})
    check_int(cfg, "threads", 1)


def validate_web_labeler(cfg: DictConfig) -> None:
    """Checks ``labeler=web`` (a person at a labeling page): the server's address, the token, the timeout."""
    from moprl.labeling.server import is_loopback

    t = OmegaConf.select(cfg, "labeler.timeout_s")
    require(t is None or (isinstance(t, (int, float)) and not isinstance(t, bool) and 0 < t < math.inf),
            f"labeler.timeout_s must be null or a positive number of seconds, got {t!r}")
    host = OmegaConf.select(cfg, "labeler.host")
    require(isinstance(host, str) and host != "", f"labeler.host must be an address, got {host!r}")
    check_int(cfg, "labeler.port", 0)
    require(cfg.labeler.port < 65536, f"labeler.port must be < 65536, got {cfg.labeler.port}")
    check_bool(cfg, "labeler.token")
    require(cfg.labeler.token or is_loopback(host), f"labeler.token=false serves {host!r} to anyone who reaches "
            "it: keep the token, or bind 127.0.0.1 and forward the port (ssh -L)")
    check_int(cfg, "labeler.frame_size", 16)
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as err:
        raise ConfigError(f"labeler=web needs the [web] extra (pip install -e '.[web]'): {err}") from None


def validate_mop_rl(cfg: DictConfig) -> None:
    """Checks the MoP-RL config up front, with one clear error per problem."""
    validate_common(cfg, labelers=("synthetic", "web"))
    check_choice(cfg, "exploration.method", {"random", "rnd_sac"})
    if cfg.exploration.method == "rnd_sac":
        for p in ("batch_size", "random_trajectories", "num_cells", "depth", "rnd_num_cells", "rnd_out_dim",
                  "rnd_steps_per_trajectory"):
            check_int(cfg, f"exploration.{p}", 1)
        for p in ("lr", "tau", "bonus_scale", "rnd_lr"):
            check_num(cfg, f"exploration.{p}", 0.0, strict=True)
        check_num(cfg, "exploration.updates_per_step")
        check_num(cfg, "exploration.gamma")
        require(cfg.exploration.gamma <= 1, "exploration.gamma must be <= 1")
    elif "action_repeat" in cfg.exploration:
        check_int(cfg, "exploration.action_repeat", 1)
    check_int(cfg, "demos.num", 0)
    if cfg.demos.num:
        check_num(cfg, "demos.noise_std")
        check_num(cfg, "demos.gain", 0.0, strict=True)
        require(make_demonstrator(cfg) is not None,
                f"demos.num must be 0 on domain {cfg.domain.name!r}: it has no scripted demonstrator")
        check_int(cfg, "demos.rollouts_per_level", 1)
        check_bool(cfg, "demos.in_refit", default=False)
        levels = list(cfg.demos.noise_levels)
        require(len(levels) >= 2 and all(0.0 <= float(e) <= 1.0 for e in levels),
                f"demos.noise_levels must be >= 2 values in [0, 1], got {levels}")
    check_int(cfg, "exploration.num_trajectories", 1)
    from moprl_recipes.latent_world import is_latent, validate_latent

    validate_latent(cfg)
    if is_latent(cfg):  # the video model (conf/dynamics/latent_video.yaml)
        for p in ("frame_size", "channels", "belief_dim", "state_dim", "hidden_dim", "epochs", "batch_size"):
            check_int(cfg, f"dynamics.{p}", 1)
        for p in ("lr", "min_std"):
            check_num(cfg, f"dynamics.{p}", 0.0, strict=True)
        for p in ("free_nats", "kl_weight", "foreground_weight"):
            check_num(cfg, f"dynamics.{p}")
        check_int(cfg, "reward.hidden_size", 1)
    else:
        for p in ("dynamics.num_cells", "dynamics.depth", "dynamics.ensemble_size", "dynamics.epochs",
                  "dynamics.batch_size", "dynamics.patience"):
            check_int(cfg, p, 1)
        check_choice(cfg, "dynamics.activation", ACTIVATIONS)
        check_choice(cfg, "dynamics.propagation", {"mean", "random"})
        check_num(cfg, "dynamics.lr", 0.0, strict=True)
        check_num(cfg, "dynamics.weight_decay")
        check_num(cfg, "dynamics.val_fraction", 0.0, strict=True)
        require(cfg.dynamics.val_fraction < 1, "dynamics.val_fraction must be < 1")
    for p in ("reward.num_members", "reward.num_cells", "reward.depth", "reward.batch_size", "reward.epochs"):
        check_int(cfg, p, 1)
    check_choice(cfg, "reward.activation", ACTIVATIONS)
    check_bool(cfg, "reward.normalize_inputs", default=False)
    check_num(cfg, "reward.lr", 0.0, strict=True)
    check_num(cfg, "reward.l2_penalty")
    if cfg.reward.get("label_noise") is not None:
        check_num(cfg, "reward.label_noise")
        require(cfg.reward.label_noise < 1, f"reward.label_noise must be in [0, 1), got {cfg.reward.label_noise}")
    check_num(cfg, "reward.rnd.weight")
    for p in ("planner.horizon", "planner.iterations", "planner.population", "planner.elites"):
        check_int(cfg, p, 1)
    require(2 <= cfg.planner.elites <= cfg.planner.population,
            f"planner.elites must be in [2, planner.population], got {cfg.planner.elites}")
    check_num(cfg, "planner.min_std")
    check_num(cfg, "planner.momentum")
    require(cfg.planner.momentum < 1, "planner.momentum must be < 1")
    check_choice(cfg, "planner.dtype", {"float32", "bfloat16"})
    check_bool(cfg, "planner.to_episode_end", default=False)
    rec_pop, rec_el = cfg.planner.get("record_population", None), cfg.planner.get("record_elites", None)
    require((rec_pop is None) == (rec_el is None),
            "planner.record_population and planner.record_elites go together (both null or both set)")
    if rec_pop is not None:
        check_int(cfg, "planner.record_population", 2)
        check_int(cfg, "planner.record_elites", 2)
        require(rec_el <= rec_pop, f"planner.record_elites must be in [2, planner.record_population], got {rec_el}")
    check_choice(cfg, "query.strategy", {"info_gain", "disagreement", "random"})
    check_int(cfg, "query.pool_size", 1)
    validate_collector(cfg)
    check_int(cfg, "train.num_episodes", 0)
    check_int(cfg, "train.queries_per_episode", 0)
    check_int(cfg, "train.max_queries", 0)
    check_int(cfg, "train.m_keep", 1)
    check_int(cfg, "train.keep_steps", 1)
    require(cfg.train.keep_steps <= cfg.domain.episode_length,
            f"train.keep_steps ({cfg.train.keep_steps}) must not exceed domain.episode_length "
            f"({cfg.domain.episode_length})")
    check_int(cfg, "train.reward_update_every", 1)
    check_bool(cfg, "train.retrain_on_same_labels")
    check_int(cfg, "train.rnd_update_every", 1)
    check_int(cfg, "train.rnd_update_steps", 0)
    check_int(cfg, "train.dynamics_update_every", 0)
    until = OmegaConf.select(cfg, "train.dynamics_update_until", default=None)
    require(until is None or (isinstance(until, int) and not isinstance(until, bool) and until >= 0),
            f"train.dynamics_update_until must be null or an int >= 0, got {until!r}")
    scratch = OmegaConf.select(cfg, "train.dynamics_refit_from_scratch", default=None)
    require(scratch is None or isinstance(scratch, bool),
            f"train.dynamics_refit_from_scratch must be null or a bool, got {scratch!r}")
    vh = OmegaConf.select(cfg, "train.dynamics_refit_val_horizon", default=None)
    require(vh is None or (isinstance(vh, int) and not isinstance(vh, bool) and vh >= 1),
            f"train.dynamics_refit_val_horizon must be null or an int >= 1, got {vh!r}")
    rlr = OmegaConf.select(cfg, "train.dynamics_refit_lr", default=None)
    require(rlr is None or (isinstance(rlr, (int, float)) and not isinstance(rlr, bool) and rlr > 0),
            f"train.dynamics_refit_lr must be null or a number > 0, got {rlr!r}")
    draw = OmegaConf.select(cfg, "train.loop_draw", default=None)
    require(draw is None or (isinstance(draw, int) and not isinstance(draw, bool) and draw >= 1),
            f"train.loop_draw must be null (the seed's own draw) or an int >= 1, got {draw!r}")
    check_int(cfg, "eval.every", 1)
    eps = OmegaConf.select(cfg, "eval.episodes")
    require(eps is not None and all(isinstance(e, int) and e >= 0 for e in eps),
            f"eval.episodes must be a list of ints >= 0, got {eps!r}")
    check_int(cfg, "eval.num_rollouts", 1)
    check_int(cfg, "eval.seed", 0)
    check_bool(cfg, "eval.rnd_bonus", default=True)
    check_bool(cfg, "eval.compare_rnd_bonus", default=False)


def validate_collector(cfg: DictConfig) -> None:
    """Checks the ``collector`` group (backend, workers, Ray and torch.distributed options)."""
    check_choice(cfg, "collector.backend", {"single", "multiprocess", "distributed", "ray"})
    check_int(cfg, "collector.num_workers", 1)
    check_bool(cfg, "collector.sync")
    backend = cfg.collector.backend
    if backend == "single":
        require(cfg.collector.num_workers == 1,
                f"collector.num_workers must be 1 with collector.backend=single, got {cfg.collector.num_workers}")
    if backend == "distributed":
        check_choice(cfg, "collector.launcher", {"mp", "submitit", "submitit_delayed"})
        port = OmegaConf.select(cfg, "collector.tcp_port")
        require(port is None or (isinstance(port, int) and 0 < port < 65535),
                f"collector.tcp_port must be null or a port number, got {port!r}")
    if backend == "ray":
        address = OmegaConf.select(cfg, "collector.ray.address")
        require(address is None or isinstance(address, str),
                f"collector.ray.address must be null or a string, got {address!r}")
        check_int(cfg, "collector.ray.num_cpus", 1)
        check_num(cfg, "collector.ray.worker_cpus", 0.0, strict=True)
        check_num(cfg, "collector.ray.worker_gpus")
        check_num(cfg, "collector.ray.worker_memory_gb", 0.0, strict=True)


# ------------------------------------------------------------------- buffers
def transitions_capacity(cfg: DictConfig) -> int:
    """Rows of the MoP-RL transitions buffer: the exploration data plus every training episode of every worker."""
    return (cfg.exploration.num_trajectories + cfg.train.num_episodes * cfg.collector.num_workers) * cfg.domain.episode_length


def candidates_capacity(cfg: DictConfig) -> int:
    """Items of the MoP-RL candidates buffer: every kept trajectory of every training episode and worker."""
    t = cfg.train
    return max(1, t.num_episodes) * cfg.collector.num_workers * t.keep_steps * t.m_keep * cfg.planner.iterations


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
