"""The command line shared by the tables of MoP-RL recipe runs: Table I (Maze-LowDim) and Table II (Maze-Image).

A table is a results file of rows (one per method), each with its tuning runs (replaced by each
tuning invocation) and its held-out attempts (appended, once per seed unless ``--reattempt``), and
a page written from that file alone. :class:`TableSpec` says which file, which page, which recipe
overrides every run of the table gets and what the final line prints; :func:`table_main` is the
command line (``--seeds``, ``--method``, ``--override``, ``--collect``, ``--render``, ...) of
``benchmarks/maze_lowdim_table.py`` and ``benchmarks/maze_image_table.py``. The running, collecting
and seed-split rules are :mod:`benchmarks.maze_lowdim_table`'s and :mod:`benchmarks.results_io`'s.

Examples:
    >>> from benchmarks.recipe_table import TableSpec
    >>> spec = TableSpec(description="demo", results_json=Path("t.json"), write_page=lambda t: None,
    ...                  empty=dict, default_method="MoP-RL", checkpoints=[18], out=Path("runs"),
    ...                  script="benchmarks/demo.py", base_overrides=["domain=maze_image"])
    >>> spec.overrides(["seed=1"])
    ['domain=maze_image', 'seed=1']
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

__all__ = ["TableSpec", "table_main"]


@dataclass
class TableSpec:
    """One table of recipe runs.

    Attributes:
        description: the command line's description.
        results_json: the results file.
        write_page: ``table -> None``, writes the page (and its figures) from the results file.
        empty: a new results file's contents.
        default_method: the row ``--method`` defaults to (and ``--render``'s final line).
        checkpoints: the training rollouts evaluated, by default.
        out: run folders go to ``OUT/<method>/seed<k>`` by default.
        script: the script's path, recorded in the held-out rows' frozen config.
        base_overrides: recipe overrides every run of the table gets, before ``--override``'s
            (recorded in the frozen config and the settings like any other).
        print_final: ``(table, method, split) -> None``, the final line; ``None``: Table I's
            (:func:`maze_lowdim_table.print_final`).
        actions: ``{flag: (help, fn)}``: a ``--flag`` that runs ``fn()`` instead of the table's runs
            (for example Table II's ``--coverage``).
        record: ``(results, run_dir) -> per-seed record``; ``None``: :func:`maze_lowdim_table.run_record`.
    """

    description: str
    results_json: Path
    write_page: Callable[[dict], None]
    empty: Callable[[], dict]
    default_method: str
    checkpoints: list[int]
    out: Path
    script: str
    base_overrides: list[str] = field(default_factory=list)
    print_final: Callable[[dict, str, str], None] | None = None
    actions: dict[str, tuple[str, Callable[[], None]]] = field(default_factory=dict)
    record: Callable[[dict, Path], dict] | None = None

    def overrides(self, extra: list[str]) -> list[str]:
        """The table's overrides, then ``extra`` (later ones win)."""
        return [*self.base_overrides, *extra]


def _final(spec: TableSpec, table: dict, method: str, split: str) -> None:
    from benchmarks import maze_lowdim_table as tbl

    (spec.print_final or tbl.print_final)(table, method, split)


def table_main(spec: TableSpec, argv: list[str] | None = None) -> None:
    """The table's command line (see ``benchmarks/maze_lowdim_table.py``'s usage)."""
    from benchmarks import maze_lowdim_table as tbl

    parser = argparse.ArgumentParser(description=spec.description)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(rio.TUNING_SEEDS))
    parser.add_argument("--checkpoints", type=int, nargs="+", default=spec.checkpoints)
    parser.add_argument("--method", default=spec.default_method)
    parser.add_argument("--override", action="append", default=[], help="a hydra override (repeatable)")
    parser.add_argument("--out", default=str(spec.out), help="run folders go to OUT/<method>/seed<k>")
    parser.add_argument("--no-write", action="store_true", help="tuning seeds only: print, leave docs/results alone")
    parser.add_argument("--notes", default=None, help="free text for the settings line (default: the overrides)")
    parser.add_argument("--collect", action="store_true",
                        help="do not run: read each seed's results.json (e.g. after running seeds in parallel)")
    parser.add_argument("--runs", nargs="+", type=Path, default=None,
                        help="with --collect: these run folders (their seeds read from results.json)")
    parser.add_argument("--reattempt", action="store_true",
                        help="held-out seeds: allow another attempt on a seed that has one (both stay logged)")
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the results file")
    for flag, (text, _) in spec.actions.items():
        parser.add_argument(f"--{flag}", action="store_true", help=text)
    args = parser.parse_args(argv)
    os.environ.setdefault("WANDB_MODE", "offline")
    for flag, (_, fn) in spec.actions.items():
        if getattr(args, flag.replace("-", "_")):
            fn()
            return
    if args.render:  # a table no run has written yet renders as empty
        table = json.loads(spec.results_json.read_text()) if spec.results_json.exists() else spec.empty()
        spec.write_page(table)
        if args.method in table["rows"]:  # the held-out seeds where the row has any, else the tuning seeds
            held = rio.reported_attempts(table["rows"][args.method].get("heldout"))
            _final(spec, table, args.method, "heldout" if held else "tuning")
        return
    if args.runs and not args.collect:
        parser.error("--runs goes with --collect")
    seeds = args.seeds
    if args.collect and args.runs:
        seeds = sorted({int(rio.read_results(d)["seed"]) for d in args.runs})
    split = rio.check_split(seeds)
    out_root = Path(args.out) / tbl.slug(args.method)
    overrides = spec.overrides(args.override)
    frozen = {"script": spec.script, "checkpoints": args.checkpoints, "overrides": overrides}
    files = {"results_json": spec.results_json, "write": spec.write_page, "empty": spec.empty}
    record = spec.record or tbl.run_record

    if split == "heldout":
        if args.no_write:
            raise rio.Refused("held-out seeds are always logged in the results file; --no-write is for tuning seeds")
        if args.collect:
            table = tbl.heldout_collect(args.method, "mop_rl", seeds, args.runs, out_root, frozen, args.reattempt,
                                        record, **files)
        else:
            for seed in seeds:
                rec = tbl.heldout_run(args.method, "mop_rl", seed, out_root, frozen, args.reattempt,
                                      lambda s, d: tbl.compose_mop_rl(s, args.checkpoints, overrides, d),
                                      tbl.run_mop_rl, record, **files)
                print(f"held-out seed {seed}: attempt {rec['attempt']} {rec['status']}", flush=True)
            table = json.loads(spec.results_json.read_text())
        for a in rio.reported_attempts(table["rows"][args.method]["heldout"]).values():
            tbl.print_seed(a["result"], args.checkpoints)
        _final(spec, table, args.method, "heldout")
        return

    t0 = time.perf_counter()
    prov = rio.provenance()  # before the runs: the commit they start from
    if args.collect:
        records = tbl.collect_tuning(args.runs or [out_root / f"seed{s}" for s in seeds], record)
    else:
        records = []
        for seed in seeds:
            cfg = tbl.compose_mop_rl(seed, args.checkpoints, overrides, out_root / f"seed{seed}")
            rio.check_split([seed], cfg.eval.seed)
            records.append(record(tbl.run_mop_rl(cfg), out_root / f"seed{seed}"))
    for rec in records:
        tbl.print_seed(rec, args.checkpoints)
    walls = [r["wall_clock_s"] for r in records if r.get("wall_clock_s") is not None]
    wall = (statistics.mean(walls) if walls else None) if args.collect else (time.perf_counter() - t0) / len(seeds)
    command = rio.command_line()
    result = tbl.tuning_set(records, args.checkpoints, command, args.notes or ", ".join(args.override)
                            or "recipe defaults", prov, wall)
    if args.no_write:
        table = spec.empty()
        table["rows"][args.method] = {"kind": "mop_rl", "tuning": result, "heldout": None}
    else:
        with rio.locked_json(spec.results_json, spec.empty()) as table:
            tbl.row_of(table, args.method, "mop_rl")["tuning"] = result
            spec.write_page(table)
    _final(spec, table, args.method, "tuning")
