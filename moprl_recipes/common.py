"""Pieces every recipe's entry point shares: run set-up, atomic JSON, the CLI wrapper, logger shutdown."""

from __future__ import annotations

import json
import os
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from moprl_recipes import factories as F
from moprl_recipes.factories import ConfigError
from moprl_recipes.run_identity import check_run_dir, config_hash, link_latest, resolve_run_dir

#: ``train.loop_draw=k`` moves the online loop's seeds by ``k`` strides (far from the env seeds of
#: exploration, ``seed + 1e6``, and of demos, ``seed + 2e6``)
LOOP_DRAW_STRIDE = 100_000_000


#: The MoP-RL recipe's generators, in order (generator ``i`` is seeded ``s * 1000 + i``; see :func:`start_run`).
MOP_RL_GENERATORS = ("dynamics", "reward", "planner", "query", "labeler", "t_keep", "dynamics_refit")


def world_generator(cfg: DictConfig) -> torch.Generator:
    """The ``dynamics`` generator of a MoP-RL run of ``cfg``, as :func:`start_run` seeds it (from ``seed``)."""
    return torch.Generator().manual_seed(int(cfg.seed) * 1000 + MOP_RL_GENERATORS.index("dynamics"))


def loop_seed(cfg: DictConfig) -> int:
    """The seed of the online loop's draws: ``seed``, or ``seed + k * LOOP_DRAW_STRIDE`` with ``train.loop_draw=k``.

    The world (exploration and dynamics fit) is drawn from ``seed`` alone, so the draws of one
    seed share one world and differ in the loop: t_keep, the planner's noise, the queries, the
    labels, the refits and the training starts.
    """
    k = OmegaConf.select(cfg, "train.loop_draw", default=None)
    return int(cfg.seed) + (int(k) * LOOP_DRAW_STRIDE if k else 0)


def start_run(cfg: DictConfig, recipe: str, generators: list[str],
              world_generators: tuple[str, ...] = ()) -> tuple[dict[str, torch.Generator], Path, Any]:
    """Checks the run folder, seeds torch once, sets the thread count, makes the logger and the named generators.

    The folder is ``cfg.run_dir``, or with ``run_dir: null`` one per config
    (:func:`~moprl_recipes.run_identity.resolve_run_dir`, with a ``latest`` link beside it);
    ``cfg.run_dir`` is set to it. A folder that holds another config's run is refused before
    anything is written. Generator ``i`` of ``generators`` is seeded ``s * 1000 + i``, where ``s``
    is ``seed`` for the ``world_generators`` and :func:`loop_seed` for the others. The
    composed config is saved as ``config.yaml`` in the run folder.

    Returns:
        ``(generators, run_dir, logger)``.

    Raises:
        ConfigError: ``run_dir`` holds a run of another config (and ``resume`` is on).
    """
    derived = not cfg.get("run_dir")
    run_dir = resolve_run_dir(cfg, recipe)
    check_run_dir(cfg, run_dir)
    with open_dict(cfg):
        cfg.run_dir = str(run_dir)
    seed_everything(cfg.seed)
    warn_if_oversubscribed(cfg.threads)
    torch.set_num_threads(cfg.threads)
    loop = loop_seed(cfg)
    gens = {name: torch.Generator().manual_seed((cfg.seed if name in world_generators else loop) * 1000 + i)
            for i, name in enumerate(generators)}
    run_dir.mkdir(parents=True, exist_ok=True)
    if derived:
        link_latest(run_dir)
    print(f"run folder: {run_dir} (config {config_hash(cfg)})", file=sys.stderr, flush=True)
    logger = F.make_logger(cfg, run_dir, f"{recipe}__{cfg.domain.name}__seed{cfg.seed}__{time.strftime('%Y%m%d-%H%M%S')}")
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    return gens, run_dir, logger


def source_commit() -> str | None:
    """The git commit of the moprl checkout running (``None`` outside a checkout), ``+dirty`` if its code changed."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        # the code only: results files that a benchmark writes into the checkout do not make a run dirty
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "moprl",
                                "moprl_recipes", "benchmarks", "pyproject.toml", "constraints.txt"],
                               cwd=here.parent, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def seed_everything(seed: int) -> None:
    """Seeds torch's, numpy's and Python's global RNGs (a checkpoint saves and restores all three)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def warn_if_oversubscribed(threads: int) -> None:
    """One line on stderr when ``threads`` exceeds the cores that the load average leaves free."""
    try:
        free = (os.cpu_count() or 1) - os.getloadavg()[0]
    except OSError:
        return
    if threads > max(1.0, round(free)):
        print(f"warning: threads={threads} but about {max(0.0, free):.1f} of {os.cpu_count()} cores are free "
              "(load average); runs sharing the cores slow each other down many-fold: pass threads=1",
              file=sys.stderr, flush=True)


def resume_or_start(algo: Any, cfg: DictConfig, results_path: Path) -> tuple[bool, list[dict]]:
    """Resumes ``algo`` from its newest valid checkpoint when ``cfg.resume`` (saying so on stderr).

    Damaged checkpoints that the resume skipped are named on stderr (they are kept aside).

    Returns:
        ``(resumed, history)``: the evaluations ``results_path`` holds when resumed (the caller keeps
        those up to the checkpoint), else ``[]``.

    Raises:
        ConfigError: the run folder has checkpoints but none is valid.
    """
    from moprl.algorithms.checkpoint import NoValidCheckpointError

    try:
        resumed = bool(cfg.resume and algo.resume())
    except NoValidCheckpointError as err:
        raise ConfigError(str(err)) from err
    for name, why in algo.checkpoints.skipped:
        print(f"skipped damaged checkpoint {name} (kept in {algo.checkpoints.root / 'damaged'}): {why}",
              file=sys.stderr, flush=True)
    if not resumed:
        return False, []
    print(f"resumed from checkpoint {algo.resumed_from.name.rsplit('-', 1)[0]} (episode {algo.episode})",
          file=sys.stderr, flush=True)
    history = json.loads(results_path.read_text()).get("history", []) if results_path.exists() else []
    return True, history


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
