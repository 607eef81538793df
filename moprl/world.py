"""A learned world: the dynamics, the data they were fitted on and what they model, as one artefact.

MoP-RL's costliest phase, exploration and the dynamics fit, depends on the
domain's world (arena, walls, physics) and not on any user's wishes. A
:class:`World` saves its result once, so that every later user's reward is
learnt against the same dynamics with no new exploration: the paper's
argument that the model's cost is amortised "by learning multiple reward
functions for different users via the same learned dynamics model".

A world folder holds:

* ``world.json``: the format, the domain's name and world parameters (its
  parameters minus the user's, :attr:`moprl.domains.Domain.user_params`),
  the real env's observation and action specs, the exploration env steps,
  the hash and settings of the config that made it, the fit's metrics;
* ``dynamics.pt``: the dynamics, a :class:`~moprl.models.DynamicsModel`
  (weights and normaliser) or, on frames, a
  :class:`~moprl.models.LatentVideoModel` (``world.json`` names the class;
  read with ``weights_only=True``);
* ``exploration_buffer/``: the exploration transitions (TorchRL's
  ``ReplayBuffer.dumps``).

:func:`save_world` writes the folder whole under a temporary name and renames
it into place, so a kill leaves no world or a complete one. :func:`load_world`
reads it and, given the env and domain it will be used with, checks the
specs, the domain and its world parameters, failing with one
:class:`WorldMismatchError` that names every difference. Each load returns
its own copy of the dynamics: a user who refits them online refits that copy,
and the saved world never changes.

Examples:
    >>> import tempfile
    >>> from moprl.domains import make_domain
    >>> from moprl.models import DynamicsModel
    >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    >>> maze = make_domain("maze_lowdim", stepping="coarse", horizon=5)
    >>> env = maze.make_env(seed=0)
    >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    >>> _ = rb.extend(env.rollout(5).exclude("done", "terminated", "truncated"))
    >>> folder = tempfile.mkdtemp() + "/world"
    >>> _ = save_world(folder, DynamicsModel(2, 2, num_cells=8, depth=1), rb, env=env, domain=maze,
    ...                env_steps=5, config_hash="abc")
    >>> world = load_world(folder, env=env, domain=maze)
    >>> world.env_steps, world.domain, len(world.load_transitions(
    ...     TensorDictReplayBuffer(storage=LazyTensorStorage(10))))
    (5, 'maze_lowdim', 5)
    >>> try:
    ...     load_world(folder, domain=make_domain("maze_lowdim", stepping="faithful", horizon=5))
    ... except WorldMismatchError as err:
    ...     print(str(err).split(": ", 1)[1])
    domain parameter stepping (world 'coarse', here 'faithful')
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from torchrl.data import ReplayBuffer, TensorSpec
from torchrl.envs import EnvBase

from moprl.files import fsync_dir
from moprl.models.dynamics import DynamicsModel
from moprl.models.latent import LatentVideoModel

__all__ = ["DYNAMICS_CLASSES", "WORLD_FORMAT", "World", "WorldMismatchError", "describe_specs", "load_world", "save_world",
           "world_params"]

#: the version of the ``world.json`` layout
WORLD_FORMAT = 1

#: the dynamics classes a world may hold, by the name ``world.json`` records (absent: ``DynamicsModel``)
DYNAMICS_CLASSES: dict[str, type] = {"DynamicsModel": DynamicsModel, "LatentVideoModel": LatentVideoModel}


class WorldMismatchError(ValueError):
    """A world used with an env or a domain it was not made for (the message names each difference)."""


def describe_specs(env: EnvBase) -> dict[str, dict[str, Any]]:
    """A JSON description of ``env``'s unbatched observation and action specs.

    Returns:
        ``{"observation": {key: leaf}, "action": {key: leaf}}``, each leaf
        ``{"class", "shape", "dtype"}`` plus ``"low"``/``"high"`` for bounded specs.
    """
    return {"observation": _leaves(env.full_observation_spec_unbatched),
            "action": _leaves(env.full_action_spec_unbatched)}


def _leaves(spec: TensorSpec) -> dict[str, Any]:
    out = {}
    for key in sorted(spec.keys(True, True), key=str):
        leaf = spec[key]
        item: dict[str, Any] = {"class": type(leaf).__name__, "shape": list(leaf.shape), "dtype": str(leaf.dtype)}
        space = getattr(leaf, "space", None)
        if getattr(space, "low", None) is not None:
            item["low"] = [round(float(v), 6) for v in space.low.reshape(-1)]
            item["high"] = [round(float(v), 6) for v in space.high.reshape(-1)]
        out["/".join(key) if isinstance(key, tuple) else key] = item
    return out


def world_params(domain: Any) -> dict[str, Any]:
    """The domain's parameters that make its world: all of them but the user's (JSON values).

    Uses ``domain.world_identity()["params"]`` (every env option, defaults filled in) where the
    domain defines it, else its ``params`` without the names in ``domain.user_params``.
    """
    method = getattr(domain, "world_identity", None)
    params = method()["params"] if callable(method) else {
        k: v for k, v in domain.params.items() if k not in getattr(domain, "user_params", ())}
    return json.loads(json.dumps(params, default=_plain))


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"a world parameter must be a plain value, got {type(value).__name__}")


@dataclasses.dataclass
class World:
    """A loaded world (see the module docstring).

    Attributes:
        path: the world folder.
        dynamics: this load's own copy of the dynamics model (in eval mode): a
            :class:`~moprl.models.DynamicsModel` or a :class:`~moprl.models.LatentVideoModel`.
        domain: the domain's registry name.
        domain_params: the domain's world parameters.
        specs: :func:`describe_specs` of the env the world was made with.
        env_steps: the real env steps its exploration spent.
        config_hash: the hash of the config that made it.
        config: the settings that made it (e.g. the exploration and dynamics groups).
        metrics: the dynamics fit's metrics.
    """

    path: Path
    dynamics: DynamicsModel | LatentVideoModel
    domain: str
    domain_params: dict[str, Any]
    specs: dict[str, Any]
    env_steps: int
    config_hash: str
    config: dict[str, Any]
    metrics: dict[str, float]

    def load_transitions(self, buffer: ReplayBuffer) -> ReplayBuffer:
        """Fills ``buffer`` with the exploration transitions (any capacity that holds them) and returns it."""
        from moprl.algorithms.checkpoint import load_replay_buffer

        load_replay_buffer(self.path / "exploration_buffer", buffer)
        return buffer

    def differences(self, env: EnvBase | None = None, domain: Any = None) -> list[str]:
        """What differs between this world and ``env``/``domain`` (empty: it can be used with them)."""
        diffs = []
        if domain is not None:
            if domain.name != self.domain:
                diffs.append(f"domain (world {self.domain!r}, here {domain.name!r})")
            else:
                here = world_params(domain)
                for k in sorted(set(here) | set(self.domain_params)):
                    a, b = self.domain_params.get(k, "<unset>"), here.get(k, "<unset>")
                    if a != b:
                        diffs.append(f"domain parameter {k} (world {a!r}, here {b!r})")
        if env is not None:
            here = json.loads(json.dumps(describe_specs(env)))
            for group in ("observation", "action"):
                saved, now = self.specs.get(group, {}), here[group]
                for k in sorted(set(saved) | set(now)):
                    if saved.get(k) != now.get(k):
                        diffs.append(f"{group} spec {k!r} (world {_brief(saved.get(k))}, here {_brief(now.get(k))})")
        return diffs

    def check(self, env: EnvBase | None = None, domain: Any = None) -> World:
        """Raises :class:`WorldMismatchError` naming each difference; returns ``self`` if there is none."""
        diffs = self.differences(env, domain)
        if diffs:
            raise WorldMismatchError(f"the world in {self.path} does not fit: {'; '.join(diffs)}")
        return self


def _brief(leaf: dict | None) -> str:
    if leaf is None:
        return "<absent>"
    bounds = f" [{leaf['low']}, {leaf['high']}]" if "low" in leaf else ""
    return f"{leaf['class']}{tuple(leaf['shape'])} {leaf['dtype']}{bounds}"


def save_world(folder: str | os.PathLike, dynamics: DynamicsModel | LatentVideoModel, transitions: ReplayBuffer, *, env: EnvBase,
               domain: Any, env_steps: int, config_hash: str, config: dict[str, Any] | None = None,
               metrics: dict[str, float] | None = None) -> Path:
    """Writes a world folder atomically and returns its path.

    Args:
        folder: the world folder (must not exist yet, or hold a complete world, which is kept).
        dynamics: the fitted dynamics model (a class in :data:`DYNAMICS_CLASSES`).
        transitions: the exploration data it was fitted on.
        env: the real env (its specs are recorded).
        domain: the :class:`~moprl.domains.Domain` it models.
        env_steps: the real env steps the exploration spent.
        config_hash: the hash of the settings that made it.
        config: those settings (JSON values), for people and for checks.
        metrics: the fit's metrics.

    Returns:
        The world folder. If another process completed the same folder first, that world is kept
        and this one discarded.
    """
    name = type(dynamics).__name__
    if DYNAMICS_CLASSES.get(name) is not type(dynamics):
        raise TypeError(f"a world holds one of {sorted(DYNAMICS_CLASSES)}, got {name}")
    folder = Path(folder).absolute()
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".tmp-{folder.name}-"))
    try:
        transitions.dumps(tmp / "exploration_buffer")
        dynamics.save(tmp / "dynamics.pt")
        meta = {"format": WORLD_FORMAT, "dynamics_class": name, "domain": domain.name, "domain_params": world_params(domain),
                "specs": describe_specs(env), "env_steps": int(env_steps), "hash": config_hash,
                "config": config or {}, "metrics": {k: float(v) for k, v in (metrics or {}).items()}}
        (tmp / "world.json").write_text(json.dumps(meta, indent=2, sort_keys=True, default=_plain))
        fsync_dir(tmp)
        try:
            os.replace(tmp, folder)
        except OSError:  # made meanwhile by another run with the same settings: keep that one
            if not (folder / "world.json").exists():
                raise
        fsync_dir(folder.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def load_world(folder: str | os.PathLike, *, env: EnvBase | None = None, domain: Any = None) -> World:
    """Reads a world folder (``weights_only=True``) and checks it against ``env`` and ``domain``.

    Args:
        folder: a folder written by :func:`save_world`.
        env: the real env it will be used with (its specs are compared), or ``None``.
        domain: the domain it will be used with (name and world parameters compared), or ``None``.

    Raises:
        FileNotFoundError: ``folder`` holds no world.
        WorldMismatchError: it does not fit ``env`` or ``domain``.
    """
    folder = Path(folder).absolute()
    meta_path = folder / "world.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{folder} holds no world (no world.json); make one with a run that explores")
    meta = json.loads(meta_path.read_text())
    if meta.get("format") != WORLD_FORMAT:
        raise WorldMismatchError(f"the world in {folder} has format {meta.get('format')!r}; "
                                 f"this moprl reads format {WORLD_FORMAT}")
    cls = DYNAMICS_CLASSES.get(meta.get("dynamics_class", "DynamicsModel"))
    if cls is None:
        raise WorldMismatchError(f"the world in {folder} holds a {meta['dynamics_class']!r}; this moprl reads "
                                 f"{sorted(DYNAMICS_CLASSES)}")
    dynamics = cls.load(folder / "dynamics.pt")
    dynamics.eval()
    world = World(path=folder, dynamics=dynamics, domain=meta["domain"], domain_params=meta["domain_params"],
                  specs=meta["specs"], env_steps=int(meta["env_steps"]), config_hash=meta["hash"],
                  config=meta.get("config", {}), metrics=meta.get("metrics", {}))
    return world.check(env, domain)
