"""Run identity: a run folder belongs to one config, and a world (the dynamics cache) to what made it.

Two configs that differ in any key outside :data:`RESUMABLE_KEYS` are two runs.
The default ``run_dir`` (``run_dir: null``) is therefore derived from the seed
and a short hash of those keys, ``<runs_root>/<recipe>/<domain>/seed<seed>-<hash>``,
so that a multirun or a sweep gives every grid point its own folder. An
explicit ``run_dir`` whose saved ``config.yaml`` differs in such a key is
refused with one :class:`~moprl_recipes.factories.ConfigError` that names each
differing key and both values, before anything is written.

The keys that may change on resume are listed here, in one place: the budget
(``train.num_episodes``), evaluation (``eval.*``), progress bars, the logger,
the labeling page's address, token switch and frame size, the thread count, and where things go (``run_dir``, ``resume``, ``runs_root``,
``worlds_dir``).

Examples:
    >>> from omegaconf import OmegaConf
    >>> a = OmegaConf.create({"seed": 0, "reward": {"num_cells": 8}, "train": {"num_episodes": 3}})
    >>> b = OmegaConf.create({"seed": 0, "reward": {"num_cells": 8}, "train": {"num_episodes": 30}})
    >>> config_hash(a) == config_hash(b)  # the budget may change on resume
    True
    >>> c = OmegaConf.create({"seed": 0, "reward": {"num_cells": 16}, "train": {"num_episodes": 3}})
    >>> config_differences(a, c)
    [('reward.num_cells', 8, 16)]
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from moprl_recipes.factories import ConfigError

__all__ = [
    "NULL_OMITTED_KEYS",
    "RESUMABLE_KEYS",
    "WORLD_KEYS",
    "check_run_dir",
    "config_differences",
    "config_hash",
    "flat_config",
    "resolve_run_dir",
    "subset_hash",
]

#: Keys (or key prefixes, ending in ``.``) that may change when a run folder is resumed.
RESUMABLE_KEYS: tuple[str, ...] = (
    "train.num_episodes",
    "eval.",
    "progress",
    "plots",
    "logger.",
    "labeler.host",  # where the labeling page is served, and how it looks: not what is learnt
    "labeler.port",
    "labeler.token",
    "labeler.frame_size",
    "threads",
    "run_dir",
    "resume",
    "runs_root",
    "worlds_dir",
)

#: What produces a world (exploration data + fitted dynamics): its cache key.
WORLD_KEYS: tuple[str, ...] = ("seed", "domain.", "exploration.", "dynamics.")

#: optional keys added after runs existed: while null ("as before") they stay out of the hash, so
#: the folders of earlier runs keep their names
NULL_OMITTED_KEYS: tuple[str, ...] = ("world", "domain.user", "train.dynamics_update_until",
                                      "unsup.random_action_repeat", "reward.label_noise", "reward.bootstrap",
                                      "train.dynamics_refit_from_scratch", "train.dynamics_refit_val_horizon",
                                      "train.dynamics_refit_lr", "train.loop_draw", "train.start_seeds",
                                      "exploration.start_seeds", "query.model_starts", "query.model_start_draw",
                                      "query.model_start_queries", "train.explore_before_fit")


def flat_config(cfg: DictConfig | dict) -> dict[str, Any]:
    """The resolved config as ``{"a.b.c": value}`` (lists kept whole)."""
    tree = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    out: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict) and node:
            for k, v in node.items():
                walk(v, f"{prefix}{k}.")
        else:
            out[prefix[:-1]] = node

    walk(tree, "")
    return out


def _matches(key: str, patterns: tuple[str, ...]) -> bool:
    return any(key == p or (p.endswith(".") and key.startswith(p)) for p in patterns)


#: optional keys whose value means the same as null ("as before"): left out of the hash like a null
AS_BEFORE_VALUES: dict[str, Any] = {"train.start_seeds": "offset", "exploration.start_seeds": "offset",
                                     "query.model_starts": 0}


def _kept(flat: dict[str, Any]) -> dict[str, Any]:
    """``flat`` without the keys that leave a run's identity as before: a null key of
    :data:`NULL_OMITTED_KEYS` (or one holding its :data:`AS_BEFORE_VALUES` value), and ``demos.*`` besides
    ``demos.num`` while it is 0 (they do nothing then; a domain file may set them for its runs with demos,
    e.g. ``demos.in_refit``, without renaming its runs without)."""
    no_demos = flat.get("demos.num") == 0
    return {k: v for k, v in flat.items()
            if not (k in NULL_OMITTED_KEYS and (v is None or (k in AS_BEFORE_VALUES and v == AS_BEFORE_VALUES[k])))
            and not (no_demos and k.startswith("demos.") and k != "demos.num")}


def _identity(cfg: DictConfig | dict) -> dict[str, Any]:
    return {k: v for k, v in _kept(flat_config(cfg)).items() if not _matches(k, RESUMABLE_KEYS)}


def _digest(obj: dict[str, Any], n: int = 10) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:n]


def config_hash(cfg: DictConfig | dict) -> str:
    """A short hex digest of every key that may not change on resume."""
    return _digest(_identity(cfg))


def subset_hash(cfg: DictConfig | dict, patterns: tuple[str, ...]) -> tuple[str, dict[str, Any]]:
    """The digest of the keys matching ``patterns`` (e.g. :data:`WORLD_KEYS`), and those keys."""
    sub = {k: v for k, v in _kept(flat_config(cfg)).items() if _matches(k, patterns)}
    return _digest(sub), sub


def config_differences(saved: DictConfig | dict, new: DictConfig | dict) -> list[tuple[str, Any, Any]]:
    """``(key, saved value, new value)`` for each non-resumable key that differs (missing: ``"<unset>"``)."""
    a, b = _identity(saved), _identity(new)
    return [(k, a.get(k, "<unset>"), b.get(k, "<unset>")) for k in sorted(set(a) | set(b))
            if k not in a or k not in b or a[k] != b[k]]


def resolve_run_dir(cfg: DictConfig, recipe: str) -> Path:
    """The run folder: ``cfg.run_dir`` if set, else ``<runs_root>/<recipe>/<domain>/seed<seed>-<hash>``."""
    if cfg.get("run_dir"):
        return Path(cfg.run_dir).absolute()
    root = Path(cfg.get("runs_root") or "runs")
    return (root / recipe / str(cfg.domain.name) / f"seed{cfg.seed}-{config_hash(cfg)}").absolute()


def link_latest(run_dir: Path) -> None:
    """Points ``<run_dir's parent>/latest`` at ``run_dir`` (best effort; a symlink)."""
    link = run_dir.parent / "latest"
    tmp = run_dir.parent / f".latest-{os.getpid()}"
    try:
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(run_dir.name)
        os.replace(tmp, link)
    except OSError:
        pass


def check_run_dir(cfg: DictConfig, run_dir: Path) -> None:
    """Refuses to resume ``run_dir`` when its saved ``config.yaml`` is another config.

    Raises:
        ConfigError: one line naming each differing key and both values.
    """
    saved_path = run_dir / "config.yaml"
    if not cfg.get("resume", True) or not saved_path.exists():
        return
    diffs = config_differences(OmegaConf.load(saved_path), cfg)
    if diffs:
        listed = "; ".join(f"{k} (saved {a!r}, now {b!r})" for k, a, b in diffs)
        raise ConfigError(
            f"run_dir {run_dir} holds a run of another config: {listed}. Only {', '.join(RESUMABLE_KEYS)} "
            "may change on resume; pick another run_dir, leave run_dir unset (one folder per config), "
            "or pass resume=false to start afresh there"
        )
