"""The recipe's parts when the world is a video model (``dynamics=latent_video``): Maze-Image and other frame domains.

On frames the MoP-RL recipe changes in what its parts are, not in its loop:

* **the world**: the exploration's frame sequences fit a :class:`~moprl.models.LatentVideoModel`
  (:func:`fit_video_model`), saved as the world's dynamics (:func:`moprl.world.save_world`);
* **the reward**: a :class:`~moprl.models.SequenceRewardEnsemble` over the video model's latents
  (an LSTM over the latent sequence; ``reward=sequence``), trained with Bradley-Terry on the pairs'
  latents;
* **planning**: :class:`~moprl.planning.CEMPlanner` in a :class:`~moprl.envs.latent_model_env.LatentModelEnv`,
  started from the latent that a :class:`~moprl.planning.LatentFilter` keeps up to date in the real env
  (:class:`~moprl.planning.FilteredPlanner`);
* **queries**: the kept candidates' latents are decoded into frames under ``keys.OBS``, which is what
  the labeler (the domain's image rule, or a person on the page) sees; the reward and the query
  selector read their latents (``keys.LATENT``);
* **RND**: the bonus is on latents, refitted on the filter's latents of each episode.

Which parts a run gets is the ``dynamics`` group's choice (``dynamics.kind``), never a domain's name.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase

from moprl import keys
from moprl_recipes.checks import ConfigError
from moprl_recipes.domain_config import with_transforms

__all__ = ["LATENT_KIND", "DecodingDataset", "filtered_env", "fit_video_model", "is_latent", "make_latent_parts", "make_video_model",
           "latent_demos", "sequences", "validate_latent"]

#: ``dynamics.kind`` of the video-model world
LATENT_KIND = "latent_video"


def is_latent(cfg: DictConfig) -> bool:
    """Whether ``cfg``'s world is a video model (``dynamics.kind == latent_video``)."""
    return OmegaConf.select(cfg, "dynamics.kind", default="mlp") == LATENT_KIND


def validate_latent(cfg: DictConfig) -> None:
    """The checks of a video-model run's config, before anything is written.

    Raises:
        ConfigError: frames without the video model (or the reverse), a frame size other than the
            env's, a reward other than ``reward=sequence``, demos, RND-SAC exploration, a dynamics
            refit or a collector backend other than ``single``, none of which the video-model path has.
    """
    frames = OmegaConf.select(cfg, "domain.obs_shape", default=None) is not None and \
        OmegaConf.select(cfg, "domain.obs_dim", default=None) is None
    if frames and not is_latent(cfg):
        raise ConfigError(f"domain={cfg.domain.name} observes frames: pass dynamics=latent_video reward=sequence "
                          "(a video model and a sequence reward; docs/components/video_model.md)")
    if not is_latent(cfg):
        return
    if not frames:
        raise ConfigError(f"dynamics=latent_video needs a domain that observes frames; {cfg.domain.name} "
                          "observes vectors (use dynamics=mlp)")
    size = int(cfg.domain.obs_shape[-1])
    if int(cfg.dynamics.frame_size) != size:
        raise ConfigError(f"dynamics.frame_size={cfg.dynamics.frame_size} but the env renders {size} x {size} "
                          f"frames: set dynamics.frame_size={size} (or domain.env.image_size)")
    if OmegaConf.select(cfg, "reward.kind", default="ensemble") != "sequence":
        raise ConfigError("dynamics=latent_video plans on latents: pass reward=sequence (the LSTM reward over "
                          "the latent sequence)")
    unsupported = [msg for bad, msg in (
        (cfg.exploration.method != "random", "exploration.method other than random (RND-SAC on pixels is not wired yet)"),
        (bool(cfg.train.dynamics_update_every), "train.dynamics_update_every (no online refit of the video model)"),
        (OmegaConf.select(cfg, "collector.backend", default="single") != "single",
         "collector.backend other than single"),
    ) if bad]
    if unsupported:
        raise ConfigError("dynamics=latent_video does not support " + "; ".join(unsupported))


# ------------------------------------------------------------------------------------------- the world
def make_video_model(cfg: DictConfig):
    """The untrained :class:`~moprl.models.LatentVideoModel` of ``cfg.dynamics``."""
    from moprl.models import LatentVideoModel

    d = cfg.dynamics
    return LatentVideoModel(int(cfg.domain.action_dim), int(d.frame_size), channels=int(d.channels),
                            belief_dim=int(d.belief_dim), state_dim=int(d.state_dim), hidden_dim=int(d.hidden_dim),
                            min_std=float(d.min_std), free_nats=float(d.free_nats), kl_weight=float(d.kl_weight),
                            foreground_weight=float(d.get("foreground_weight") or 0.0))


def sequences(transitions: Any, episode_length: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The exploration's episodes as ``(frames [N, T + 1, 1, S, S] uint8, actions [N, T, A])``.

    ``transitions`` holds whole fixed-length episodes in order (as
    :func:`moprl.pretrain.exploration.collect_random` collects them): a TensorDict ``[N * T]``.
    """
    n = transitions.shape[0]
    if n % episode_length:
        raise ValueError(f"{n} exploration transitions are not whole episodes of {episode_length} steps")
    eps = transitions.reshape(n // episode_length, episode_length)
    obs, nxt = eps.get(keys.OBS), eps.get(keys.NEXT_OBS)
    if obs.dtype != torch.uint8:
        raise ValueError(f"the exploration's {keys.OBS!r} must be uint8 frames, got {obs.dtype}")
    return torch.cat([obs, nxt[:, -1:]], 1), eps.get(keys.ACTION).float()


def fit_video_model(cfg: DictConfig, model, transitions: Any, gen: torch.Generator,
                    progress: Callable[[int, float], None] | None = None) -> dict[str, float]:
    """Fits ``model`` on the exploration's frame sequences, one epoch at a time; returns the fit's metrics.

    ``progress(epoch, loss)`` is called after each epoch.
    """
    d = cfg.dynamics
    frames, actions = sequences(transitions, int(cfg.domain.episode_length))
    chunk = OmegaConf.select(cfg, "dynamics.chunk_len", default=None)
    losses = model.fit(frames, actions, epochs=int(d.epochs), batch_size=int(d.batch_size), lr=float(d.lr),
                       chunk_len=None if chunk is None else int(chunk), generator=gen, progress=progress)
    return {"train/loss": losses[-1], "train/loss_first_epoch": losses[0], "epochs": float(len(losses)),
            "sequences": float(frames.shape[0])}


def exploration_latents(model, transitions: Any, episode_length: int) -> torch.Tensor:
    """The filter's latents of every exploration frame, ``[N * (T + 1), D]`` (what RND is first fitted on)."""
    frames, actions = sequences(transitions, episode_length)
    with torch.no_grad():
        return model.observe(frames, actions).reshape(-1, model.latent_dim)


def latent_demos(model, demos: Any) -> Any:
    """The demos ``[K, T]`` with the filter's latents added (``keys.LATENT`` and ``("next", keys.LATENT)``), in place.

    D-REX on frames runs on latents: behaviour cloning and the ε-noise rollouts in the latent model
    start from the demos' filtered latents, as the planner starts from the filter's.
    """
    frames = torch.cat([demos.get(keys.OBS), demos.get(keys.NEXT_OBS)[:, -1:]], 1)
    with torch.no_grad():
        lat = model.observe(frames, demos.get(keys.ACTION).float())
    demos.set(keys.LATENT, lat[:, :-1])
    demos.set((keys.NEXT, keys.LATENT), lat[:, 1:])
    return demos


class DecodingDataset:
    """A preference dataset in front of which pairs that hold only latents get their decoded frames.

    D-REX's ranked pairs come from rollouts in the latent model: before they are stored, their
    latents are decoded under ``keys.OBS``, so that every stored pair holds what a person would see
    (the page and the plots read it) beside what the reward reads. Everything else is the dataset's.
    """

    def __init__(self, dataset: Any, model) -> None:
        self._dataset = dataset
        self._model = model

    def append(self, pairs: Any, source: str, labeler_id: str) -> int:
        if keys.OBS not in pairs.keys():
            pairs = pairs.clone(False)
            pairs.set(keys.OBS, self._model.decode(pairs.get(keys.LATENT)))
        return self._dataset.append(pairs, source=source, labeler_id=labeler_id)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._dataset, name)


# ------------------------------------------------------------------------------------------- the parts
def _transformed(make_env: Callable[..., EnvBase], latent_filter, **kwargs) -> EnvBase:
    return with_transforms(make_env(**kwargs), *latent_filter.make_env_transforms())


def filtered_env(make_env: Callable[..., EnvBase], latent_filter) -> Callable[..., EnvBase]:
    """``make_env`` with the filter's ``InitTracker`` and latent primer appended (what the policy needs)."""
    return functools.partial(_transformed, make_env, latent_filter)


def make_latent_parts(cfg: DictConfig, model, action_spec, gens: dict[str, torch.Generator]) -> dict[str, Any]:
    """The reward, RND bonus, latent model env and filtered planner of a video-model run.

    Returns:
        ``{"reward", "rnd", "model_env", "planner", "latent_filter"}``.
    """
    from moprl.envs.latent_model_env import LatentModelEnv
    from moprl.models import RNDBonus, SequenceRewardEnsemble
    from moprl.planning import FilteredPlanner, LatentFilter
    from moprl_recipes import factories as F

    r = cfg.reward
    reward = SequenceRewardEnsemble(model.latent_dim, int(cfg.domain.action_dim) if r.use_action else None,
                                    num_members=int(r.num_members), hidden_size=int(r.hidden_size),
                                    num_cells=int(r.num_cells), depth=int(r.depth),
                                    activation=F.ACTIVATIONS[r.activation], obs_key=keys.LATENT,
                                    out_key=keys.REWARD)
    rnd = None
    if r.rnd.weight:
        rnd = RNDBonus(model.latent_dim, num_cells=r.rnd.num_cells, depth=r.rnd.depth, out_dim=r.rnd.out_dim,
                       lr=r.rnd.lr, obs_key=keys.LATENT)
    model_env = LatentModelEnv(model, reward, action_spec, num_members=int(r.num_members), rnd=rnd,
                               rnd_weight=float(r.rnd.weight) if rnd is not None else 0.0,
                               sample=False)  # prior means: the planner's generator is its only stream
    latent_filter = LatentFilter(model)
    planner = FilteredPlanner(latent_filter, F.make_planner(cfg, model_env, gens["planner"]), frames_key=keys.OBS)
    return {"reward": reward, "rnd": rnd, "model_env": model_env, "planner": planner, "latent_filter": latent_filter}
