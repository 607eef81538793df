"""The recipes' worlds: make one (exploration + dynamics fit) or use one, as a :class:`moprl.world.World`.

Without ``world``, a run looks for the world its settings make under
``<worlds_dir>/<domain>/seed<seed>-<hash>`` (the hash over the seed, the
domain's world parameters, the exploration and the dynamics settings; a
user's own parameters, such as the maze's goal, do not enter it) and makes it
if it is missing; its exploration env steps count for the run. With
``world=PATH`` (a world folder, or a folder name under
``<worlds_dir>/<domain>/``), the run uses that world: it explores nothing,
fits nothing and counts 0 exploration env steps; the world's exploration and
dynamics settings become the run's (they are part of what the run is), and a
world of another seed, domain or spec is refused before anything is written.
"""

from __future__ import annotations

import functools
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict
from tqdm.auto import tqdm

from moprl.domains import get_domain
from moprl.pretrain.exploration import collect_random
from moprl.world import World, WorldMismatchError, load_world, save_world
from moprl_recipes import factories as F
from moprl_recipes import latent_world as LW
from moprl_recipes import state_domains as SD
from moprl_recipes.run_identity import WORLD_KEYS, subset_hash

__all__ = ["adopt_world_settings", "build_world", "explore_and_fit_dynamics", "resolve_world", "world_dir",
           "world_subset"]

#: the settings a world carries into a run that uses it
_CARRIED = ("exploration", "dynamics")


def _bar(enabled: bool, **kw):
    return tqdm(disable=not enabled, dynamic_ncols=True, file=sys.stderr, **kw)


def world_subset(cfg: DictConfig) -> tuple[str, dict[str, Any]]:
    """The digest and the keys of what makes ``cfg``'s world (a user's own parameters left out)."""
    user = tuple(getattr(get_domain(str(cfg.domain.name)), "user_params", ()))
    drop = ("domain.user", *(f"domain.env.{name}" for name in user))
    _, sub = subset_hash(cfg, WORLD_KEYS)
    sub = {k: v for k, v in sub.items() if not any(k == d or k.startswith(d + ".") for d in drop)}
    digest, _ = subset_hash(sub, tuple(sub))
    return digest, sub


def world_dir(cfg: DictConfig) -> Path:
    """The folder of the world that ``cfg`` makes or reuses, ``<worlds_dir>/<domain>/seed<seed>-<hash>``."""
    digest, _ = world_subset(cfg)
    return Path(cfg.worlds_dir).absolute() / str(cfg.domain.name) / f"seed{cfg.seed}-{digest}"


def resolve_world(cfg: DictConfig) -> Path | None:
    """``cfg.world`` as a world folder (a path, or a name under ``<worlds_dir>/<domain>/``), or ``None``."""
    name = OmegaConf.select(cfg, "world", default=None)
    if not name:
        return None
    for candidate in (Path(str(name)), Path(cfg.worlds_dir) / str(cfg.domain.name) / str(name)):
        if (candidate / "world.json").is_file():
            return candidate.absolute()
    raise F.ConfigError(f"world={name}: no world there (looked for world.json in {Path(str(name)).absolute()} "
                        f"and {(Path(cfg.worlds_dir) / str(cfg.domain.name) / str(name)).absolute()})")


def adopt_world_settings(cfg: DictConfig) -> Path | None:
    """With ``world`` set: checks its seed and sets the run's exploration and dynamics settings to the world's.

    Called before the run folder is chosen, so that the run's identity holds what its world is.

    Raises:
        ConfigError: no world there, or one made for another seed, domain, domain parameters or specs.
    """
    folder = resolve_world(cfg)
    if folder is None:
        return None
    meta = json.loads((folder / "world.json").read_text())
    saved = meta.get("config", {})
    if "format" not in meta:
        raise F.ConfigError(f"world={folder}: made by an older moprl (no format); delete it and run once "
                            "without world= to make it again")
    if meta.get("domain") != str(cfg.domain.name):
        raise F.ConfigError(f"world={folder} is a {meta.get('domain')!r} world; this run's domain is "
                            f"{cfg.domain.name!r}")
    if "seed" in saved and saved["seed"] != cfg.seed:
        raise F.ConfigError(f"world={folder} was made with seed {saved['seed']}; this run has seed {cfg.seed} "
                            f"(one world per seed: pass seed={saved['seed']} or use that seed's world)")
    domain = F.make_domain(cfg)
    probe = F.make_env_fn(cfg, count_steps=False)(seed=cfg.seed)
    try:
        load_world(folder, env=probe, domain=domain)
    except WorldMismatchError as err:
        raise F.ConfigError(str(err)) from err
    finally:
        probe.close()
    with open_dict(cfg):
        for group in _CARRIED:
            values = {k[len(group) + 1:]: v for k, v in saved.items() if k.startswith(group + ".")}
            if values:
                cfg[group] = OmegaConf.create(_unflatten(values))
    return folder


def _unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        node = tree
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return tree


def _check_settings(cfg: DictConfig, world: World) -> None:
    _, wanted = world_subset(cfg)
    saved = world.config
    diffs = [f"{k} (world {saved.get(k, '<unset>')!r}, now {wanted.get(k, '<unset>')!r})"
             for k in sorted(set(saved) | set(wanted)) if saved.get(k, "<unset>") != wanted.get(k, "<unset>")]
    if diffs:
        raise F.ConfigError(f"the world in {world.path} was made by another config: {'; '.join(diffs)}; "
                            "delete the folder or point worlds_dir elsewhere")


def _load(cfg: DictConfig, folder: Path, domain, env) -> World:
    try:
        world = load_world(folder, env=env, domain=domain)
    except WorldMismatchError as err:
        raise F.ConfigError(str(err)) from err
    _check_settings(cfg, world)
    return world


def explore_and_fit_dynamics(cfg: DictConfig, make_env, transitions, gen, logger) -> tuple[Any, int, World]:
    """Phase 1: the run's world, made (exploration and the dynamics fit) or found; the transitions filled.

    A world does not depend on the run's other settings, so runs that differ only in, say, the
    query strategy or the user's goal share it. Each run gets its own copy of the dynamics.

    Returns:
        ``(dynamics, exploration env steps counted for this run, world)``: 0 steps with ``world=``.
    """
    domain = F.make_domain(cfg)
    probe = make_env(seed=cfg.seed)
    try:
        given = resolve_world(cfg)
        if given is not None:
            world = _load(cfg, given, domain, probe)
            world.load_transitions(transitions)
            return world.dynamics, 0, world
        folder = world_dir(cfg)
        if (folder / "world.json").exists():
            world = _load(cfg, folder, domain, probe)
            world.load_transitions(transitions)
            return world.dynamics, world.env_steps, world
        world = _make(cfg, folder, make_env, transitions, gen, logger, domain, probe)
        return world.dynamics, world.env_steps, world
    finally:
        probe.close()


def build_world(cfg: DictConfig, logger=None) -> tuple[World, Any]:
    """The world a MoP-RL run of ``cfg`` makes or finds, without the run: seeded as the run seeds it
    (:func:`~moprl_recipes.common.seed_everything` and the run's ``dynamics`` generator), so a later run
    of the same settings finds the same world. For benchmarks that study worlds.

    Returns:
        ``(world, transitions)``: the world and a buffer holding its exploration data.
    """
    import torch

    from moprl_recipes.common import seed_everything, world_generator

    seed_everything(cfg.seed)
    torch.set_num_threads(cfg.threads)
    transitions = F.make_transitions_buffer(F.transitions_capacity(cfg))
    _, _, world = explore_and_fit_dynamics(cfg, F.make_env_fn(cfg, count_steps=False), transitions,
                                           world_generator(cfg), logger)
    return world, transitions


def _make(cfg: DictConfig, folder: Path, make_env, transitions, gen, logger, domain, probe) -> World:
    folder.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".scratch-{folder.name}-"))
    try:
        n = cfg.exploration.num_trajectories
        if cfg.exploration.method == "random":
            collect = functools.partial(collect_random, action_repeat=int(cfg.exploration.get("action_repeat", 1)))
        else:
            collect = SD.make_explorer(cfg)
        t_explore = time.perf_counter()
        with _bar(cfg.progress, total=n, desc=f"explore ({cfg.exploration.method})", unit="traj") as bar:
            buffer, env_steps = collect(
                make_env(seed=F.env_seed_for(cfg, "exploration")),
                n,
                max_steps=cfg.domain.episode_length,
                storage_dir=str(scratch),
                seed=cfg.seed,
                progress=lambda done, _steps: bar.update(done - bar.n),
            )
        t_explore = time.perf_counter() - t_explore
        transitions.extend(buffer[: len(buffer)].clone())
        del buffer
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    t0 = time.perf_counter()
    if LW.is_latent(cfg):  # a video model, fitted on the exploration's frame sequences
        dynamics = LW.make_video_model(cfg)
        with _bar(cfg.progress, total=cfg.dynamics.epochs, desc="fit video model", unit="epoch") as bar:
            def on_epoch(epoch: int, loss: float) -> None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}")

            metrics = LW.fit_video_model(cfg, dynamics, transitions[: len(transitions)], gen, progress=on_epoch)
    else:
        dynamics = F.make_dynamics(cfg)
        with _bar(cfg.progress, total=cfg.dynamics.epochs, desc="fit dynamics", unit="epoch") as bar:
            def progress(epoch: int, m: dict) -> None:
                bar.update(1)
                bar.set_postfix(val=f"{m.get('val/loss', float('nan')):.4f}")

            trainer = F.make_dynamics_trainer(cfg, dynamics, gen, progress=progress)
            metrics = trainer.train(transitions)
    metrics["time/dynamics_fit_s"] = time.perf_counter() - t0
    metrics["budget/exploration_env_steps"] = env_steps
    metrics["time/exploration_s"] = t_explore
    F.log_metrics(logger, {f"dynamics/{k}" if "/" not in k else k: v for k, v in metrics.items()}, 0)
    digest, subset = world_subset(cfg)
    save_world(folder, dynamics, transitions, env=probe, domain=domain, env_steps=env_steps, config_hash=digest,
               config=subset, metrics=metrics)
    # what is on disk is the world (another run may have completed the same folder first): use that
    transitions.empty()
    world = _load(cfg, folder, domain, probe)
    world.load_transitions(transitions)
    return world

