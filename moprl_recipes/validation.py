"""The recipes' config checks: every value checked before any work starts, one clear error per problem.

Re-exported by :mod:`moprl_recipes.factories` (``F.validate_mop_rl``), so the recipes keep one import.
"""

from __future__ import annotations

import math

from omegaconf import DictConfig, OmegaConf
from torch import nn

from moprl_recipes.checks import (
    ConfigError,
    check_bool,
    check_choice,
    check_int,
    check_num,
    check_optional,
    require,
)
from moprl_recipes.domain_config import (
    START_SEEDS,
    check_domain,
    eval_planner_config,
    make_demonstrator,
    make_domain,
)

__all__ = ["ACTIVATIONS", "validate_collector", "validate_common", "validate_mop_rl", "validate_planner",
           "validate_web_labeler"]

#: the activation names the dynamics and reward groups accept
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "silu": nn.SiLU,
    "swish": nn.SiLU,
    "selu": nn.SELU,
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "leaky_relu": nn.LeakyReLU,
    "elu": nn.ELU,
}


def validate_common(cfg: DictConfig, labelers: tuple[str, ...] = ("synthetic",)) -> None:
    """Checks the groups every recipe shares (domain, labeler, logger, seed); ``labelers``: the kinds the recipe runs."""
    check_int(cfg, "seed")
    check_int(cfg, "domain.episode_length", 1)
    for group in ("exploration", "train"):  # null: "offset", the seeds of every run made before the key
        check_choice(cfg, f"{group}.start_seeds", {None, *START_SEEDS})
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
    check_choice(cfg, "exploration.method", {"random", "rnd_sac", "model_rnd"})
    if cfg.exploration.method == "model_rnd":
        for p in ("random_trajectories", "refit_every", "rnd_steps", "rnd_batch_size", "horizon", "iterations",
                  "population", "elites"):
            check_int(cfg, f"exploration.{p}", 1)
        require(2 <= cfg.exploration.elites <= cfg.exploration.population,
                "exploration.elites must be in [2, exploration.population]")
        require(cfg.exploration.random_trajectories < cfg.exploration.num_trajectories,
                "exploration.random_trajectories must be below exploration.num_trajectories (else nothing is planned)")
    elif cfg.exploration.method == "rnd_sac":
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
    if cfg.reward.get("bootstrap") is not None:
        require(isinstance(cfg.reward.bootstrap, bool),
                f"reward.bootstrap must be true, false or null, got {cfg.reward.bootstrap!r}")
    if cfg.reward.get("label_noise") is not None:
        check_num(cfg, "reward.label_noise")
        require(cfg.reward.label_noise < 1, f"reward.label_noise must be in [0, 1), got {cfg.reward.label_noise}")
    check_num(cfg, "reward.rnd.weight")
    validate_planner(cfg)
    extra = OmegaConf.select(cfg, "eval.planner", default=None)
    if extra:
        require(OmegaConf.is_dict(extra), f"eval.planner must be a mapping of planner options, got {extra!r}")
        unknown = sorted(set(extra) - set(cfg.planner))
        require(not unknown, f"eval.planner sets {unknown}, which are not options of the planner group "
                f"(it has {sorted(cfg.planner)})")
        require(not is_latent(cfg),
                "eval.planner is for vector worlds; a video-model run evaluates with its training planner")
        validate_planner(eval_planner_config(cfg))
    check_choice(cfg, "query.strategy", {"info_gain", "disagreement", "random"})
    check_int(cfg, "query.pool_size", 1)
    check_optional(check_int, cfg, "query.model_starts", 0)  # null/0: queries from the episode's own states only
    if OmegaConf.select(cfg, "query.model_start_draw", default=None) is not None:
        check_choice(cfg, "query.model_start_draw", {"spread", "uniform"})
    require(not (OmegaConf.select(cfg, "query.model_starts", default=None) and is_latent(cfg)),
            "query.model_starts plans from stored vector states; a video-model run queries from its episodes only")
    validate_collector(cfg)
    check_int(cfg, "train.num_episodes", 0)
    check_int(cfg, "train.queries_per_episode", 0)
    check_int(cfg, "train.max_queries", 0)
    check_int(cfg, "train.m_keep", 1)
    check_int(cfg, "train.keep_steps", 1)
    if OmegaConf.select(cfg, "query.model_start_queries", default=None) is not None:
        check_int(cfg, "query.model_start_queries", 1)
        require(bool(OmegaConf.select(cfg, "query.model_starts", default=None)),
                "query.model_start_queries caps the pairs asked from model starts; set query.model_starts too")
        require(cfg.query.model_start_queries <= cfg.train.queries_per_episode,
                f"query.model_start_queries ({cfg.query.model_start_queries}) must not exceed "
                f"train.queries_per_episode ({cfg.train.queries_per_episode})")
    require(cfg.train.keep_steps <= cfg.domain.episode_length,
            f"train.keep_steps ({cfg.train.keep_steps}) must not exceed domain.episode_length "
            f"({cfg.domain.episode_length})")
    check_int(cfg, "train.reward_update_every", 1)
    check_bool(cfg, "train.retrain_on_same_labels")
    check_int(cfg, "train.rnd_update_every", 1)
    check_int(cfg, "train.rnd_update_steps", 0)
    check_int(cfg, "train.dynamics_update_every", 0)
    check_optional(check_int, cfg, "train.dynamics_update_until", 0)
    check_optional(check_bool, cfg, "train.dynamics_refit_from_scratch")
    check_optional(check_bool, cfg, "train.explore_before_fit")
    if OmegaConf.select(cfg, "train.explore_before_fit", default=None):
        require(cfg.reward.rnd.weight > 0,
                "train.explore_before_fit plans the first episodes on the RND bonus alone; set reward.rnd.weight > 0")
        require(cfg.collector.backend == "single",
                f"train.explore_before_fit needs collector=single (the workers' model envs do not follow the "
                f"switch), got collector.backend={cfg.collector.backend!r}")
    check_optional(check_int, cfg, "train.dynamics_refit_val_horizon", 1)
    check_optional(check_num, cfg, "train.dynamics_refit_lr", 0.0, strict=True)
    check_optional(check_int, cfg, "train.loop_draw", 1)  # null: the seed's own draw of the online loop
    check_int(cfg, "eval.every", 1)
    eps = OmegaConf.select(cfg, "eval.episodes")
    require(eps is not None and all(isinstance(e, int) and e >= 0 for e in eps),
            f"eval.episodes must be a list of ints >= 0, got {eps!r}")
    check_int(cfg, "eval.num_rollouts", 1)
    check_int(cfg, "eval.seed", 0)
    check_bool(cfg, "eval.rnd_bonus", default=True)
    check_bool(cfg, "eval.compare_rnd_bonus", default=False)


def validate_planner(cfg: DictConfig) -> None:
    """Checks the ``planner`` group."""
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
