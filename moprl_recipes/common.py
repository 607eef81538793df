"""Pieces every recipe's entry point shares: run set-up, atomic JSON, the CLI wrapper, logger shutdown."""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from moprl_recipes import factories as F
from moprl_recipes.factories import ConfigError


def start_run(cfg: DictConfig, recipe: str, generators: list[str]) -> tuple[dict[str, torch.Generator], Path, Any]:
    """Seeds torch once, sets the thread count, makes the run folder, the logger and the named generators.

    Generator ``i`` of ``generators`` is seeded ``seed * 1000 + i``. The composed config is saved
    as ``config.yaml`` in the run folder.

    Returns:
        ``(generators, run_dir, logger)``.
    """
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    gens = {name: torch.Generator().manual_seed(cfg.seed * 1000 + i) for i, name in enumerate(generators)}
    run_dir = Path(cfg.run_dir).absolute()
    run_dir.mkdir(parents=True, exist_ok=True)
    logger = F.make_logger(cfg, run_dir, f"{recipe}__{cfg.domain.name}__seed{cfg.seed}__{time.strftime('%Y%m%d-%H%M%S')}")
    OmegaConf.save(cfg, run_dir / "config.yaml")
    return gens, run_dir, logger


def set_aside(run_dir: Path, names: tuple[str, ...]) -> list[Path]:
    """Renames the non-empty ``run_dir / name`` folders to ``name.old-<time>`` so that a run starts afresh.

    Used when a recipe is told not to resume: the labels and checkpoints of the
    earlier run in the same folder are kept, but no longer read.

    Returns:
        The new paths of the folders moved.
    """
    moved = []
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for name in names:
        src = run_dir / name
        if not (src.is_dir() and any(src.iterdir())):
            continue
        dst, k = run_dir / f"{name}.old-{stamp}", 1
        while dst.exists():
            dst, k = run_dir / f"{name}.old-{stamp}-{k}", k + 1
        os.replace(src, dst)
        moved.append(dst)
    return moved


def write_json(path: Path, obj: Any) -> None:
    """Writes ``obj`` as JSON through a temporary file and ``os.replace``."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)


def finish_logger(logger, cfg: DictConfig) -> None:
    """Closes a wandb run (other torchrl loggers need nothing)."""
    if logger is not None and cfg.logger.backend == "wandb" and hasattr(logger, "experiment"):
        logger.experiment.finish()


def cli(
    run: Callable[[DictConfig], dict[str, Any]],
    cfg: DictConfig,
    extra: str = "",
    metric: str = "eval/success_rate",
) -> float | None:
    """Runs a recipe; a config error exits with status 2 and one line; prints the final figures.

    ``extra`` is a format string over the results dict, appended to the final line.
    ``metric`` leads the line (``eval/success_rate`` -> ``success_rate=...``;
    ``eval/return`` for domains without a success rule).
    """
    try:
        res = run(cfg)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        sys.exit(2)
    value = res[metric]
    print(
        f"{metric.split('/')[-1]}={value:.3f} episodes={res['episodes']} queries={res['num_queries']} "
        f"env_steps={res['env_steps']}{extra.format(**res)} seed={res['seed']} "
        f"results={Path(cfg.run_dir).absolute() / 'results.json'}"
    )
    return value
