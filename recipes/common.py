"""Pieces every recipe's entry point shares: atomic JSON, the CLI wrapper, logger shutdown."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from recipes.factories import ConfigError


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
