"""A finished run folder, opened for reading: its config, results and latest checkpoint, checked.

The tools that use a finished run (:mod:`moprl_recipes.replay`, :mod:`moprl_recipes.export_labels`)
open it here and get one clear :class:`RunFolderError` for a folder that is not one: no
``config.yaml``, no checkpoint that loads, a run still under way. Nothing in the folder is
changed (a damaged checkpoint is skipped, not moved; see
:meth:`~moprl.algorithms.checkpoint.CheckpointDir.load_latest`), and everything is loaded with
``torch.load(..., weights_only=True)``.

The tools take ``key=value`` arguments like the recipes (``run_dir=runs/my_run``) as well as
``--key value`` flags; :func:`parse_args` accepts both.

Examples:
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     try:
    ...         open_run(d)
    ...     except RunFolderError as err:
    ...         "no config.yaml" in str(err)
    True
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

__all__ = ["RunFolder", "RunFolderError", "cli_main", "open_run", "parse_args"]

_KEY_VALUE = re.compile(r"^(?P<key>[A-Za-z_][\w.-]*)=(?P<value>.*)$", re.DOTALL)


class RunFolderError(ValueError):
    """The folder is not a finished run that the tool can read (the message says why and what to do)."""


@dataclasses.dataclass
class RunFolder:
    """A run folder opened for reading.

    Attributes:
        path: the folder (absolute).
        cfg: its ``config.yaml`` (the composed, resolved config the run was made with).
        results: its ``results.json`` (``{}`` if the run wrote none yet).
        checkpoint: the newest checkpoint's folder that loads (``None`` if not asked for).
        episode: the training episodes that checkpoint holds (``None`` without one).
        finished: whether the run did its ``train.num_episodes`` and wrote its results.
    """

    path: Path
    cfg: DictConfig
    results: dict[str, Any]
    checkpoint: Path | None
    episode: int | None
    finished: bool


def _what_a_run_holds(path: Path) -> str:
    return (f"{path} is not a run folder: a run folder is what `python -m moprl_recipes.mop_rl` (or .pebble) "
            "writes (config.yaml, checkpoints/, preferences/, results.json)")


def open_run(run_dir: str | Path, need_checkpoint: bool = True, allow_unfinished: bool = False) -> RunFolder:
    """Opens and checks a run folder.

    Args:
        run_dir: the folder.
        need_checkpoint: also load its latest checkpoint (refuse a folder without one).
        allow_unfinished: accept a run that has not done its ``train.num_episodes`` (its latest
            checkpoint then holds fewer episodes).

    Returns:
        The :class:`RunFolder`.

    Raises:
        RunFolderError: not a folder, no ``config.yaml``, no checkpoint that loads, or (unless
            ``allow_unfinished``) a run that has not finished.
    """
    from moprl.algorithms.checkpoint import CheckpointDir, NoValidCheckpointError

    path = Path(run_dir).expanduser().absolute()
    if not path.is_dir():
        raise RunFolderError(f"run_dir {str(path)!r} is not a folder")
    if not (path / "config.yaml").is_file():
        raise RunFolderError(f"{_what_a_run_holds(path)}; it has no config.yaml")
    try:
        cfg = OmegaConf.load(path / "config.yaml")
    except Exception as err:  # noqa: BLE001 - any parse error is the same problem for the user
        raise RunFolderError(f"cannot read {path / 'config.yaml'}: {err}") from err
    if not isinstance(cfg, DictConfig) or "train" not in cfg or "domain" not in cfg:
        raise RunFolderError(f"{path / 'config.yaml'} is not a recipe's config (no train or domain group)")
    results: dict[str, Any] = {}
    if (path / "results.json").is_file():
        try:
            results = json.loads((path / "results.json").read_text())
        except ValueError as err:
            raise RunFolderError(f"cannot read {path / 'results.json'}: {err}") from err
    checkpoint, episode = None, None
    if need_checkpoint:
        try:
            state, checkpoint = CheckpointDir(path / "checkpoints").load_latest()
        except NoValidCheckpointError as err:
            raise RunFolderError(str(err)) from err
        if state is None:
            raise RunFolderError(f"{path} holds no checkpoint (checkpoints/ is missing or empty): the run "
                                 "has not finished an episode yet")
        episode = int(state["episode"])
    planned = int(OmegaConf.select(cfg, "train.num_episodes", default=0) or 0)
    done = int(results.get("episodes", -1)) if results else -1
    finished = bool(results) and done >= planned and (episode is None or episode >= planned)
    if not finished and not allow_unfinished:
        where = (f"its latest checkpoint holds episode {episode} of {planned}" if episode is not None
                 else f"results.json reports {max(done, 0)} of {planned} episodes")
        if not results:
            where = "it has no results.json"
        raise RunFolderError(f"the run in {path} has not finished ({where}): let it finish (rerun its command "
                             "to resume it), or pass --allow-unfinished to use what it holds now")
    return RunFolder(path, cfg, results, checkpoint, episode, finished)


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> argparse.Namespace:
    """``parser.parse_args`` that also takes the recipes' ``key=value`` form (``run_dir=PATH``).

    ``key=value`` becomes ``--key=value``; ``-`` and ``_`` are the same in a key
    (``--allow-unfinished`` and ``allow_unfinished=true`` both work; a flag's value
    ``true``/``false`` switches it).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    flags = {a.dest: a for a in parser._actions if a.option_strings}
    out = []
    for arg in argv:
        m = _KEY_VALUE.match(arg) if not arg.startswith("-") else None
        if m is None:
            out.append(arg)
            continue
        dest = m["key"].replace("-", "_")
        action = flags.get(dest)
        if action is not None and action.nargs == 0:  # a switch: key=true / key=false
            value = m["value"].strip().lower()
            if value not in ("true", "false", "1", "0", "yes", "no"):
                parser.error(f"{m['key']} takes true or false, got {m['value']!r}")
            if value in ("true", "1", "yes"):
                out.append(action.option_strings[0])
            continue
        out.append(f"--{dest}={m['value']}")
    return parser.parse_args(out)


def add_dest_aliases(parser: argparse.ArgumentParser) -> None:
    """Lets every ``--some-flag`` also be spelled ``--some_flag``."""
    for action in parser._actions:
        for opt in list(action.option_strings):
            if opt.startswith("--") and "-" in opt[2:]:
                alias = "--" + opt[2:].replace("-", "_")
                if alias not in parser._option_string_actions:
                    parser._option_string_actions[alias] = action
                    action.option_strings.append(alias)


def cli_main(run: Callable[[argparse.Namespace], int], parser: argparse.ArgumentParser,
             argv: Sequence[str] | None = None) -> int:
    """Parses the arguments and runs ``run(args)``; a :class:`RunFolderError` is one line and status 2."""
    add_dest_aliases(parser)
    args = parse_args(parser, argv)
    try:
        return run(args)
    except RunFolderError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
