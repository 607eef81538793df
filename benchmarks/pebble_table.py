"""The PEBBLE rows of Table I (Maze-LowDim): success over 16 eval rollouts at 50, 100 and 200 training rollouts.

Runs ``moprl_recipes.pebble`` once per seed with the paper's budget (150
unsupervised rollouts, 60 queries in all, the same synthetic labeler as
MoP-RL) and evaluates on the true env after 50, 100 and 200 training
rollouts. The rows are merged into ``docs/results/maze_lowdim.json`` under
``"PEBBLE"`` (beside MoP-RL's, with the real env steps of each method) and the
table ``docs/results/maze_lowdim.md`` is rewritten by
``benchmarks/maze_lowdim_table.py``'s ``write_markdown``.

Usage:
    python benchmarks/pebble_table.py --seeds 0 1 2
    python benchmarks/pebble_table.py --seeds 0 1 2 --jobs 3          # seeds in parallel processes
    python benchmarks/pebble_table.py --seeds 0 --override feedback.strategy=entropy --no-write
    python benchmarks/pebble_table.py --seeds 0 1 2 --from-runs       # re-tabulate the runs under --out
    python benchmarks/pebble_table.py --runs DIR_A/seed0 DIR_B/seed0   # tabulate given run dirs (later wins)

Final line: ``pebble_success_50=A pebble_success_100=B pebble_success_200=C`` (mean over seeds).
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

from hydra import compose, initialize_config_dir  # noqa: E402

from benchmarks.maze_lowdim_table import PAPER, RESULTS_JSON, write_markdown  # noqa: E402

METHOD = "PEBBLE"


def seed_overrides(seed: int, checkpoints: list[int], unsup: int, queries: int, overrides: list[str],
                   run_dir: Path, threads: int) -> list[str]:
    return [
        f"seed={seed}",
        f"unsup.num_episodes={unsup}",
        f"train.num_episodes={max(checkpoints)}",
        f"eval.episodes=[{','.join(map(str, checkpoints))}]",
        f"feedback.max_queries={queries}",
        f"run_dir={run_dir}",
        "logger=csv",
        "progress=false",
        f"threads={threads}",
        *overrides,
    ]


def run_seed(seed: int, checkpoints: list[int], unsup: int, queries: int, overrides: list[str], out_root: str,
             threads: int) -> dict:
    """Runs one seed of the recipe; returns its results dict."""
    os.environ.setdefault("WANDB_MODE", "offline")
    from moprl_recipes.pebble.main import run

    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        cfg = compose("pebble", overrides=seed_overrides(seed, checkpoints, unsup, queries, overrides,
                                                         Path(out_root) / f"seed{seed}", threads))
    t0 = time.perf_counter()
    res = run(cfg)
    res["wall_clock_this_call_s"] = time.perf_counter() - t0
    return res


def _load() -> dict:
    return json.loads(RESULTS_JSON.read_text()) if RESULTS_JSON.exists() else {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--unsup", type=int, default=150, help="unsupervised rollouts")
    parser.add_argument("--queries", type=int, default=60, help="the total query budget")
    parser.add_argument("--override", action="append", default=[], help="a hydra override (repeatable)")
    parser.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    parser.add_argument("--threads", type=int, default=None, help="torch threads per seed (default 2, 1 with --jobs > 1)")
    parser.add_argument("--out", default=str(ROOT / "runs" / "table1" / METHOD))
    parser.add_argument("--from-runs", action="store_true", help="read each seed's results.json instead of running")
    parser.add_argument("--runs", nargs="+", default=None,
                        help="run dirs to tabulate (their results.json, finished or not); for a (seed, checkpoint) "
                             "present in several, the later dir wins")
    parser.add_argument("--method", default=METHOD,
                        help='the row name, e.g. "PEBBLE (BPref settings)" for an ablation (default: PEBBLE)')
    parser.add_argument("--note", default="", help="free text appended to the entry's notes")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/results alone")
    args = parser.parse_args()
    threads = args.threads or (1 if args.jobs > 1 else 2)

    t0 = time.perf_counter()
    if args.runs:
        by_seed: dict[int, dict] = {}
        for d in args.runs:
            res = json.loads((Path(d) / "results.json").read_text())
            prev = by_seed.get(res["seed"])
            if prev is not None:  # merge histories: the later run's checkpoints replace the earlier's
                hist = {h["episode"]: h for h in prev["history"]}
                hist.update({h["episode"]: h for h in res["history"]})
                res = dict(res, history=[hist[k] for k in sorted(hist)])
            by_seed[res["seed"]] = res
        args.seeds = sorted(by_seed)
        per_seed = [by_seed[s] for s in args.seeds]
    elif args.from_runs:
        per_seed = [json.loads((Path(args.out) / f"seed{s}" / "results.json").read_text()) for s in args.seeds]
    elif args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
            futs = [pool.submit(run_seed, s, args.checkpoints, args.unsup, args.queries, args.override, args.out,
                                threads) for s in args.seeds]
            per_seed = [f.result() for f in futs]
    else:
        per_seed = [run_seed(s, args.checkpoints, args.unsup, args.queries, args.override, args.out, threads)
                    for s in args.seeds]
    elapsed = time.perf_counter() - t0

    success = {str(c): [] for c in args.checkpoints}
    env_steps: dict[str, int] = {}
    for seed, res in zip(args.seeds, per_seed, strict=True):
        hist = {h["episode"]: h for h in res["history"]}
        for c in args.checkpoints:
            if c in hist:
                success[str(c)].append(hist[c]["eval/success_rate"])
                env_steps[str(c)] = int(hist[c]["budget/env_steps"])  # unsupervised + training steps
        print(f"seed={seed} " + " ".join(
            f"pebble_success_{c}={hist[c]['eval/success_rate']:.3f}" for c in args.checkpoints if c in hist)
            + f" wall_s={res['wall_clock_s']:.0f} queries={res['num_queries']} labels={res['num_labels']}"
            + f" env_steps={res['env_steps']} (unsup {res['env_steps_unsup']} + train {res['env_steps_training']})",
            flush=True)
    wall = statistics.mean(r["wall_clock_s"] for r in per_seed)
    cfg0 = per_seed[0]["config"]
    notes = (
        f"{args.unsup} unsupervised rollouts ({cfg0['unsup']['random_episodes']} random), "
        f"{cfg0['feedback']['strategy']} queries of {cfg0['feedback']['segment_len']}-step segments, "
        f"{cfg0['feedback']['queries_per_feed']} every {cfg0['feedback']['feed_every']} rollouts, "
        f"SAC {cfg0['sac']['depth']}x{cfg0['sac']['num_cells']} batch {cfg0['train']['batch_size']} UTD "
        f"{cfg0['train']['updates_per_step']}, reward {cfg0['reward']['num_members']}x"
        f"({cfg0['reward']['depth']}x{cfg0['reward']['num_cells']} {cfg0['reward']['activation']}, tanh), "
        f"labeler mode={cfg0['labeler']['mode']}; env steps = unsupervised + training"
        + (f"; seeds ran {args.jobs} at a time (wall clock per seed is each process's own)" if args.jobs > 1 else "")
        + ("".join(f"; {o}" for o in args.override))
        + (f"; {args.note}" if args.note else "")
    )
    entry = {
        "success": success,
        "env_steps": env_steps,
        "queries": cfg0["feedback"]["max_queries"],
        "seeds": args.seeds,
        "wall_clock_s_per_seed": wall,
        "date": time.strftime("%Y-%m-%d"),
        "command": "python benchmarks/pebble_table.py"
                   + (f' --method "{args.method}"' if args.method != METHOD else "")
                   + ((" --runs " + " ".join(args.runs)) if args.runs else
                      " --seeds " + " ".join(map(str, args.seeds)) + (f" --jobs {args.jobs}" if args.jobs > 1 else "")
                      + "".join(f" --override {o}" for o in args.override)),
        "notes": notes,
    }
    if not args.no_write:
        table = _load()
        table[args.method] = entry
        RESULTS_JSON.parent.mkdir(parents=True, exist_ok=True)
        RESULTS_JSON.write_text(json.dumps(table, indent=2) + "\n")
        write_markdown(table)
    print(f"paper: {PAPER.get(args.method, '-')}; elapsed_s={elapsed:.0f}", flush=True)
    means = {c: statistics.mean(v) if v else float("nan") for c, v in success.items()}
    print(" ".join(f"pebble_success_{c}={means[c]:.3f}" for c in success))


if __name__ == "__main__":
    main()
