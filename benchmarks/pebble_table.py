"""The PEBBLE rows of Table I (Maze-LowDim): success over 16 eval rollouts at 50, 100 and 200 training rollouts.

Runs ``moprl_recipes.pebble`` once per seed with the paper's budget (150
unsupervised rollouts, 60 queries in all, the same synthetic labeler as
MoP-RL) and evaluates on the true env after 50, 100 and 200 training
rollouts. The rows go into ``docs/results/maze_lowdim.json`` under
``"PEBBLE"`` (beside MoP-RL's, with the real env steps of each method) and the
page ``docs/results/maze_lowdim.md`` is rendered from that file by
``benchmarks/maze_lowdim_table.py``'s ``render``. The seed split and the held-out
attempts log are the same as there (``benchmarks/results_io.py``).

Usage:
    python benchmarks/pebble_table.py --seeds 0 1 2
    python benchmarks/pebble_table.py --seeds 0 1 2 --jobs 3          # seeds in parallel processes
    python benchmarks/pebble_table.py --seeds 0 --override feedback.strategy=entropy --no-write
    python benchmarks/pebble_table.py --seeds 0 1 2 --collect         # re-tabulate the runs under --out
    python benchmarks/pebble_table.py --collect --runs DIR_A/seed0 DIR_B/seed0   # tuning: later dir wins
    python benchmarks/pebble_table.py --seeds 100 --out ~/runs/heldout          # a held-out seed, once

Final line: ``pebble_success_50=A pebble_success_100=B pebble_success_200=C split=S seeds=K,...``
(mean over the row's seeds of the split).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402
from benchmarks.maze_lowdim_table import (  # noqa: E402
    DEFAULT_OUT,
    RESULTS_JSON,
    collect_tuning,
    empty_table,
    heldout_collect,
    heldout_run,
    print_final,
    print_seed,
    row_of,
    slug,
    tuning_set,
    write_page,
)

METHOD = "PEBBLE"
SCRIPT = "benchmarks/pebble_table.py"


def pebble_line(_method: str, means: dict[str, float]) -> str:
    return " ".join(f"pebble_success_{c}={m:.3f}" for c, m in means.items())


def seed_overrides(seed: int, checkpoints: list[int], unsup: int, queries: int, overrides: list[str],
                   run_dir: Path, threads: int) -> list[str]:
    return [
        f"seed={seed}",
        f"unsup.num_episodes={unsup}",
        f"train.num_episodes={max(checkpoints)}",
        f"eval.episodes=[{','.join(map(str, checkpoints))}]",
        f"eval.seed={rio.eval_seed_for(seed)}",
        f"feedback.max_queries={queries}",
        f"run_dir={run_dir}",
        "logger=csv",
        "progress=false",
        f"threads={threads}",
        *overrides,
    ]


def compose_pebble(seed: int, opts: dict, run_dir: Path):
    from hydra import compose, initialize_config_dir

    from moprl_recipes.pebble.main import validate_pebble

    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        cfg = compose("pebble", overrides=seed_overrides(seed, opts["checkpoints"], opts["unsup"], opts["queries"],
                                                         opts["overrides"], run_dir, opts["threads"]))
    validate_pebble(cfg)  # a config error stops here, before a held-out attempt is logged
    return cfg


def run_pebble(cfg) -> dict:
    os.environ.setdefault("WANDB_MODE", "offline")
    from moprl_recipes.pebble.main import run

    return run(cfg)


def run_record(res: dict, run_dir: Path) -> dict:
    """One PEBBLE run's figures at each evaluation (env steps: unsupervised + training)."""
    return rio.run_record(res, run_dir, ("feedback", "max_queries"), "budget/queries")


def one_seed(seed: int, opts: dict) -> dict:
    """Runs one seed (a held-out one as a logged attempt); returns its record (held-out: the attempt)."""
    out_root = Path(opts["out_root"])
    if rio.split_of(seed) == "heldout":
        return heldout_run(opts["method"], "pebble", seed, out_root, opts["frozen"], opts["reattempt"],
                           lambda s, d: compose_pebble(s, opts, d), run_pebble, run_record, write=write_page)
    run_dir = out_root / f"seed{seed}"
    cfg = compose_pebble(seed, opts, run_dir)
    rio.check_split([seed], cfg.eval.seed)
    return run_record(run_pebble(cfg), run_dir)


def merged_results(run_dirs: list[Path]) -> dict[int, dict]:
    """``{seed: results}`` of the given folders; for a (seed, checkpoint) present in several, the later folder wins."""
    by_seed: dict[int, dict] = {}
    for d in run_dirs:
        res = rio.read_results(d)
        res["_run_dir"] = str(d)
        prev = by_seed.get(int(res["seed"]))
        if prev is not None:
            hist = {h["episode"]: h for h in prev["history"]}
            hist.update({h["episode"]: h for h in res["history"]})
            res = dict(res, history=[hist[k] for k in sorted(hist)])
        by_seed[int(res["seed"])] = res
    return dict(sorted(by_seed.items()))


def settings_note(cfg0: dict, unsup: int, jobs: int, overrides: list[str], note: str) -> str:
    return (
        f"{unsup} unsupervised rollouts ({cfg0['unsup']['random_episodes']} random), "
        f"{cfg0['feedback']['strategy']} queries of {cfg0['feedback']['segment_len']}-step segments, "
        f"{cfg0['feedback']['queries_per_feed']} every {cfg0['feedback']['feed_every']} rollouts, "
        f"SAC {cfg0['sac']['depth']}x{cfg0['sac']['num_cells']} batch {cfg0['train']['batch_size']} UTD "
        f"{cfg0['train']['updates_per_step']}, reward {cfg0['reward']['num_members']}x"
        f"({cfg0['reward']['depth']}x{cfg0['reward']['num_cells']} {cfg0['reward']['activation']}, tanh), "
        f"labeler mode={cfg0['labeler']['mode']}; env steps = unsupervised + training"
        + (f"; seeds ran {jobs} at a time (wall clock per seed is each process's own)" if jobs > 1 else "")
        + "".join(f"; {o}" for o in overrides)
        + (f"; {note}" if note else "")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(rio.TUNING_SEEDS))
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--unsup", type=int, default=150, help="unsupervised rollouts")
    parser.add_argument("--queries", type=int, default=60, help="the total query budget")
    parser.add_argument("--override", action="append", default=[], help="a hydra override (repeatable)")
    parser.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    parser.add_argument("--threads", type=int, default=None, help="torch threads per seed (default 2, 1 with --jobs > 1)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="run folders go to OUT/<method>/seed<k>")
    parser.add_argument("--collect", "--from-runs", dest="collect", action="store_true",
                        help="read each seed's results.json instead of running")
    parser.add_argument("--runs", nargs="+", type=Path, default=None,
                        help="with --collect: these run folders (tuning seeds: for a (seed, checkpoint) present in "
                             "several, the later folder wins; held-out seeds: each folder is one attempt)")
    parser.add_argument("--method", default=METHOD,
                        help='the row name, e.g. "PEBBLE (BPref settings)" for an ablation (default: PEBBLE)')
    parser.add_argument("--note", default="", help="free text appended to the row's settings")
    parser.add_argument("--no-write", action="store_true", help="tuning seeds only: print, leave docs/results alone")
    parser.add_argument("--reattempt", action="store_true",
                        help="held-out seeds: allow another attempt on a seed that has one (both stay logged)")
    args = parser.parse_args()
    if args.runs and not args.collect:
        args.collect = True  # --runs alone has always meant: tabulate these folders
    threads = args.threads or (1 if args.jobs > 1 else 2)
    seeds = sorted({int(rio.read_results(d)["seed"]) for d in args.runs}) if args.runs else args.seeds
    split = rio.check_split(seeds)
    out_root = Path(args.out) / slug(args.method)
    frozen = {"script": SCRIPT, "checkpoints": args.checkpoints, "unsup": args.unsup, "queries": args.queries,
              "overrides": args.override}
    opts = {"method": args.method, "checkpoints": args.checkpoints, "unsup": args.unsup, "queries": args.queries,
            "overrides": args.override, "threads": threads, "out_root": str(out_root), "frozen": frozen,
            "reattempt": args.reattempt}

    t0 = time.perf_counter()
    prov = rio.provenance()  # before the runs: the commit they start from
    if split == "heldout":
        if args.no_write:
            raise rio.Refused("held-out seeds are always logged in the results file; --no-write is for tuning seeds")
        if args.collect:
            table = heldout_collect(args.method, "pebble", seeds, args.runs, out_root, frozen, args.reattempt,
                                    run_record, write=write_page)
        else:
            if args.jobs > 1:
                with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
                    attempts = [f.result() for f in [pool.submit(one_seed, s, opts) for s in seeds]]
            else:
                attempts = [one_seed(s, opts) for s in seeds]
            for a in attempts:
                print(f"held-out seed {a['seed']}: attempt {a['attempt']} {a['status']}", flush=True)
            table = json.loads(RESULTS_JSON.read_text())
        for a in rio.reported_attempts(table["rows"][args.method]["heldout"]).values():
            print_seed(a["result"], args.checkpoints, "pebble_success")
        print_final(table, args.method, "heldout", pebble_line)
        return

    if args.collect and args.runs:
        merged = merged_results(args.runs)
        records = [run_record(res, Path(res["_run_dir"])) for res in merged.values()]
        cfg0 = next(iter(merged.values()))["config"]
    elif args.collect:
        records = collect_tuning([out_root / f"seed{s}" for s in seeds], run_record)
        cfg0 = rio.read_results(out_root / f"seed{seeds[0]}")["config"]
    else:
        if args.jobs > 1:
            with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
                records = [f.result() for f in [pool.submit(one_seed, s, opts) for s in seeds]]
        else:
            records = [one_seed(s, opts) for s in seeds]
        cfg0 = rio.read_results(out_root / f"seed{seeds[0]}")["config"]
    for rec in records:
        rio.check_split([rec["seed"]], rec["eval_seed"])
        print_seed(rec, args.checkpoints, "pebble_success")
    walls = [r["wall_clock_s"] for r in records if r.get("wall_clock_s") is not None]
    result = tuning_set(records, args.checkpoints, rio.command_line(),
                        settings_note(cfg0, args.unsup, args.jobs, args.override, args.note), prov,
                        statistics.mean(walls) if walls else None)
    if args.no_write:
        table = empty_table()
        table["rows"][args.method] = {"kind": "pebble", "tuning": result, "heldout": None}
    else:
        with rio.locked_json(RESULTS_JSON, empty_table()) as table:
            row_of(table, args.method, "pebble")["tuning"] = result
            write_page(table)
    paper = table["paper"].get(args.method, "-")
    print(f"paper: {paper}; elapsed_s={time.perf_counter() - t0:.0f}", flush=True)
    print_final(table, args.method, "tuning", pebble_line)


if __name__ == "__main__":
    main()
