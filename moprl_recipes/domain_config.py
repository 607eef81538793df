"""The recipes' ``domain`` group: the domain object, the real env's factory and the domain's checks.

``domain.name`` selects a registered :class:`moprl.domains.Domain` (``domain.module`` names a
module to import first, where a user's own domain registers itself) and ``domain.env`` holds
its plain parameters. ``domain.obs_dim``, ``domain.action_dim`` and ``domain.episode_length``
size the models and buffers; :func:`check_domain` checks them against the domain.
:mod:`moprl_recipes.factories` re-exports everything here.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
from collections.abc import Callable

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import Compose, EnvBase, StepCounter, TransformedEnv

from moprl import keys
from moprl.domains import DOMAINS, Domain
from moprl.envs.episode_seed import EpisodeSeed
from moprl_recipes.checks import ConfigError, require

__all__ = ["check_domain", "eval_metric", "make_demonstrator", "make_domain", "make_env_fn", "make_seeded_env",
           "eval_env_fn", "eval_planner_config", "plans_to_episode_end", "env_seed_base", "env_seed_for",
           "START_SEEDS", "START_SEED_OFFSETS"]

#: ``exploration.start_seeds`` / ``train.start_seeds`` null or ``offset``: the env seed of a use's first episode is the
#: run's seed plus this offset (episode ``n`` adds ``n``), as in every run made before the keys existed
START_SEED_OFFSETS = {"train": 0, "exploration": 1_000_000, "demos": 2_000_000}
#: the values of ``exploration.start_seeds`` and ``train.start_seeds`` (null reads as ``offset``)
START_SEEDS = ("offset", "independent")


def env_seed_base(seed: int, use: str, start_seeds: str | None = None) -> int:
    """The env seed of the first episode of ``use`` (``train``, ``exploration`` or ``demos``) in a run of ``seed``;
    its episode ``n`` is seeded ``base + n`` (:class:`~moprl.envs.episode_seed.EpisodeSeed`).

    With ``start_seeds`` ``None`` or ``"offset"``, ``seed`` plus :data:`START_SEED_OFFSETS`: runs of consecutive
    seeds then share all but one of their episode starts, shifted by one episode. With ``"independent"``, a
    number hashed from ``(use, seed)``, below ``2**31 - 2**20``: the runs of different seeds draw unrelated starts.

    Examples:
        >>> env_seed_base(7, "exploration"), env_seed_base(7, "train", "offset")
        (1000007, 7)
        >>> a, b = env_seed_base(7, "train", "independent"), env_seed_base(8, "train", "independent")
        >>> abs(a - b) > 1_000, a == env_seed_base(7, "train", "independent")
        (True, True)
    """
    if use not in START_SEED_OFFSETS:
        raise ValueError(f"use must be one of {sorted(START_SEED_OFFSETS)}, got {use!r}")
    if start_seeds is None or start_seeds == "offset":
        return int(seed) + START_SEED_OFFSETS[use]
    if start_seeds != "independent":
        raise ValueError(f"start_seeds must be one of {list(START_SEEDS)} or None, got {start_seeds!r}")
    digest = hashlib.blake2b(f"moprl-starts/{use}/{int(seed)}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % (2**31 - 2**20)


#: the config group whose ``start_seeds`` draws each use's starts (the world's, or the run's own)
START_SEEDS_GROUP = {"train": "train", "demos": "train", "exploration": "exploration"}


def env_seed_for(cfg: DictConfig, use: str, seed: int | None = None) -> int:
    """:func:`env_seed_base` of ``seed`` (default the config's ``seed``; the recipe passes the online loop's for
    ``train``) for ``use``, drawn as the config's ``<group>.start_seeds`` says (:data:`START_SEEDS_GROUP`: the
    world's ``exploration`` group for the exploration, ``train`` for the run's training episodes and demos)."""
    if use not in START_SEEDS_GROUP:
        raise ValueError(f"use must be one of {sorted(START_SEEDS_GROUP)}, got {use!r}")
    mode = OmegaConf.select(cfg, f"{START_SEEDS_GROUP[use]}.start_seeds", default=None)
    return env_seed_base(int(cfg.seed if seed is None else seed), use, mode)


def make_domain(cfg: DictConfig) -> Domain:
    """The domain object of ``cfg.domain``: ``DOMAINS[domain.name](**domain.env)``, for ``domain.user`` if set.

    ``domain.user`` (optional, absent by default, so that it changes no existing run's config
    hash: ``+domain.user=B`` on the command line) names one of the domain's synthetic users
    (:attr:`moprl.domains.Domain.users`, e.g. the maze's ``A``, ``B``, ``C``): the domain is
    made with that user's parameters (:meth:`~moprl.domains.Domain.for_user`).

    ``domain.module`` (optional) names a module to import first: a user's own domain
    registers itself there (:func:`moprl.domains.register_domain`), so that it needs no
    change to moprl.

    Raises:
        ConfigError: the module does not import, the name is not registered, the domain
            refuses its parameters, or ``domain.user`` is unknown or set beside a user parameter.
    """
    module = OmegaConf.select(cfg, "domain.module", default=None)
    if module:
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ConfigError(f"domain.module: cannot import {module!r}: {err}") from err
    name = OmegaConf.select(cfg, "domain.name")
    require(name in DOMAINS, f"domain.name must be one of {sorted(DOMAINS)}, got {name!r}")
    params = OmegaConf.to_container(cfg.domain.env, resolve=True) if OmegaConf.select(cfg, "domain.env") else {}
    try:
        domain = DOMAINS.make(name, **params)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"domain.env: {err}") from err
    user = OmegaConf.select(cfg, "domain.user", default=None)
    if user is None:
        return domain
    users = sorted(type(domain).users)
    require(isinstance(user, str) and user in type(domain).users,
            f"domain.user must be one of {users} (domain {name!r}), got {user!r}")
    given = sorted(set(params) & set(domain.user_params))
    require(not given, f"domain.user={user} and domain.env.{', domain.env.'.join(given)} both set the user's "
                       "wishes; give one of them")
    try:
        return domain.for_user(user)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"domain.user={user}: {err}") from err


def check_domain(cfg: DictConfig, domain: Domain) -> None:
    """Checks ``domain.env`` (one env is made) and that ``domain.obs_dim``, ``domain.action_dim`` and
    ``domain.episode_length`` agree with the domain."""
    try:
        obs, act, length = domain.observation_spec(), domain.action_spec(), domain.episode_length
    except (TypeError, ValueError) as err:
        raise ConfigError(f"domain.env: {err}") from err
    name = cfg.domain.name
    for key, want in (("obs_dim", obs.shape[0] if len(obs.shape) == 1 else None), ("action_dim", act.shape[-1]),
                      ("episode_length", length)):
        got = OmegaConf.select(cfg, f"domain.{key}", default=None)
        require(want is None or got == want, f"domain.{key} must be {want} (domain {name!r}), got {got!r}")


def eval_metric(cfg: DictConfig) -> str:
    """The metric that leads a run's final line: the domain's, or the success rate when the config names
    no valid domain (the run then stops with that config error)."""
    try:
        return make_domain(cfg).eval_metric
    except ConfigError:
        return "eval/success_rate"


# ---------------------------------------------------------------------- envs
def make_seeded_env(make: Callable[..., EnvBase], seed: int | None = None, count_steps: bool = False,
                    **kwargs) -> EnvBase:
    """``make(seed=seed, **kwargs)``, with per-episode seeds and optionally TorchRL's ``StepCounter``.

    With a ``seed``, :class:`~moprl.envs.episode_seed.EpisodeSeed` makes episode ``n``'s start a
    function of ``seed + n`` alone, so that an env made with ``seed + k`` at a resume starts where
    the uninterrupted run's env started its ``k``-th episode. ``count_steps`` adds
    ``StepCounter`` (writes ``keys.STEP_COUNT``).
    """
    parts = ([EpisodeSeed(seed)] if seed is not None else []) + (
        [StepCounter(step_count_key=keys.STEP_COUNT)] if count_steps else [])
    return with_transforms(make(seed=seed, **kwargs), *parts)


def with_transforms(env: EnvBase, *transforms) -> EnvBase:
    """``env`` with ``transforms`` appended: to its own transforms if it is a ``TransformedEnv`` (e.g.
    Hopper's, rather than nesting envs), else in a new one; ``env`` itself when there are none."""
    if not transforms:
        return env
    if isinstance(env, TransformedEnv):
        for t in transforms:
            env.append_transform(t)
        return env
    return TransformedEnv(env, Compose(*transforms))


def plans_to_episode_end(cfg: DictConfig) -> bool:
    """Whether the planner's horizon stops at the episode end (``planner.to_episode_end``)."""
    return bool(OmegaConf.select(cfg, "planner.to_episode_end", default=False))


def eval_planner_config(cfg: DictConfig) -> DictConfig:
    """The config the evaluation plans with: ``cfg`` itself when ``eval.planner`` is null (or empty, or absent), else a
    copy whose ``planner`` group has ``eval.planner``'s values merged in (and ``eval.planner`` null).

    ``eval.planner`` changes the evaluation planner only (for example ``{horizon: 30, to_episode_end:
    true}``): the training planner, its query candidates and so the whole trained run are the same with
    or without it, as its config hash is (``eval.*`` is not hashed).
    """
    overrides = OmegaConf.select(cfg, "eval.planner", default=None)
    if not overrides:
        return cfg
    out = OmegaConf.merge(cfg, {"planner": overrides})
    out.eval.planner = None
    return out


def eval_env_fn(cfg: DictConfig) -> Callable[..., EnvBase]:
    """The env factory the evaluations plan in: :func:`make_env_fn` of :func:`eval_planner_config` (with the
    step counter when the evaluation planner plans to the episode's end)."""
    return make_env_fn(eval_planner_config(cfg))


def make_env_fn(cfg: DictConfig, count_steps: bool | None = None) -> Callable[..., EnvBase]:
    """A picklable env factory ``make_env(seed=None)`` for the configured domain.

    Args:
        cfg: the recipe config.
        count_steps: add TorchRL's ``StepCounter`` (``keys.STEP_COUNT``). ``None`` (default)
            means ``planner.to_episode_end``: the planner then knows how much of the episode is
            left. Exploration and PEBBLE pass ``False``: their TorchRL collectors count the
            steps themselves (``max_frames_per_traj``) and refuse an env that already does.
    """
    if count_steps is None:
        count_steps = plans_to_episode_end(cfg)
    return functools.partial(make_seeded_env, make_domain(cfg).make_env, count_steps=bool(count_steps))


def make_demonstrator(cfg: DictConfig):
    """The domain's scripted demonstrator with the ``demos`` group's settings, or ``None`` if it has none."""
    d = cfg.demos
    return make_domain(cfg).demonstrator(noise_std=float(d.noise_std), gain=float(d.gain),
                                         generator=torch.Generator().manual_seed(cfg.seed + 7))
