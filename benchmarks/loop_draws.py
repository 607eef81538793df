"""Maze-LowDim MoP-RL: how much of a run's success is its seed's world, and how much the draw of its online loop.

Each seed's world (exploration data and dynamics fit) is drawn from the seed; ``train.loop_draw=k``
keeps that world and redraws the online loop (t_keep, the planner's noise, the queries and their
labels, the dynamics refits, the training starts). Several draws per seed of one setting split the
run-to-run spread into a between-seed part (the worlds) and a within-seed part (the loop). Two
settings on the same seeds and draws are compared seed by seed, the seed the unit of the bootstrap.

Usage:
    # run (one process, seeds and draws in turn; each run folder <out>/<setting>/d<k>/seed<s>)
    python benchmarks/loop_draws.py --setting defaults --seeds 0 1 2 3 8 --draws 0 1 2
    python benchmarks/loop_draws.py --setting "refit lr 1e-4" --seeds 0 1 2 3 8 --draws 0 1 2 \\
        --override train.dynamics_refit_lr=1e-4
    # register finished run folders (run elsewhere or in parallel) under a setting, then rewrite the page
    python benchmarks/loop_draws.py --setting defaults --runs RUN_DIR [RUN_DIR ...]
    python benchmarks/loop_draws.py --setting "a lever" --runs RUN_DIR ... --against "defaults rerun"  # its reference
    python benchmarks/loop_draws.py --render        # the page from the committed JSON only

Writes ``docs/results/maze_loop_draws.json`` (a setting's runs replaced per seed and draw) and the
page ``docs/results/maze_loop_draws.md``, with the dated analysis of
``benchmarks/analysis/maze_loop_draws.md``. Tuning seeds only: a held-out seed is run once per row in
``maze_lowdim_table.py``, never redrawn here. Final line per setting:
``setting=… runs=N seeds=K success_30=… within_seed_std_30=… between_seed_std_30=…``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "maze_loop_draws.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_loop_draws.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_loop_draws.md"
CHECKPOINTS = (18, 24, 30)
DEFAULT_OUT = Path.home() / "runs" / "loop_draws"


def record_of(run_dir: Path) -> dict:
    """One finished run's figures, with its loop draw (0: the seed's own)."""
    from benchmarks.maze_lowdim_table import run_record

    res = rio.read_results(run_dir)
    if not rio.complete(res, CHECKPOINTS):
        raise rio.Refused(f"{run_dir}: not finished (no evaluation at each of {list(CHECKPOINTS)})")
    rec = run_record(res, run_dir)
    rio.check_split([rec["seed"]], rec["eval_seed"])
    if rio.split_of(rec["seed"]) != "tuning":
        raise rio.Refused(f"{run_dir}: seed {rec['seed']} is held out; loop draws are measured on tuning seeds only")
    rec["loop_draw"] = int(res.get("loop_draw") or 0)
    rec["overrides"] = sorted(_non_default(res))
    return rec


@functools.cache
def _defaults(seed: int):
    """The recipe's default config for ``seed`` as the table composes it (once per seed)."""
    from benchmarks.maze_lowdim_table import compose_mop_rl

    return compose_mop_rl(seed, list(CHECKPOINTS), [], Path("run"))  # run_dir is not part of a setting


def _non_default(res: dict) -> list[str]:
    """The run's settings that differ from the recipe's defaults for its seed (the setting as it ran)."""
    from moprl_recipes.run_identity import config_differences

    return [f"{k}={new}" for k, _, new in config_differences(_defaults(int(res["seed"])), res["config"])
            if k not in ("train.loop_draw", "world")]


def _pct(x: float | None) -> str:
    return "–" if x is None else rio.pct(x)


def _num(x: float | None) -> str:
    return "nan" if x is None else f"{x:.3f}"


def cell(values: list[float | None]) -> str:
    return " / ".join(_pct(v) for v in values)


def setting_stats(runs: list[dict], c: int) -> dict:
    """At checkpoint ``c``: the mean over runs, per seed the draws' mean, the pooled within-seed std
    (the loop's spread on one world), the std of the seed means (the worlds'), and the bootstrap over seeds."""
    by_seed: dict[int, list[float]] = {}
    for r in runs:
        if str(c) in r["success"]:
            by_seed.setdefault(r["seed"], []).append(r["success"][str(c)])
    means = {s: statistics.fmean(v) for s, v in sorted(by_seed.items())}
    multi = [v for v in by_seed.values() if len(v) > 1]
    within = (math.sqrt(sum(statistics.variance(v) * (len(v) - 1) for v in multi) / sum(len(v) - 1 for v in multi))
              if multi else None)
    values = [x for v in by_seed.values() for x in v]
    return {"runs": len(values), "mean": statistics.fmean(values) if values else None,
            "perfect_runs": sum(x == 1.0 for x in values),
            "five_perfect": (sum(x == 1.0 for x in values) / len(values)) ** 5 if values else None,
            "seed_means": {str(s): m for s, m in means.items()},
            "within_seed_std": within,
            "between_seed_std": statistics.stdev(means.values()) if len(means) > 1 else None,
            "over_seeds": rio.summarize(list(means.values()))}


def paired(a: list[dict], b: list[dict], c: int) -> dict:
    """``b`` minus ``a`` at checkpoint ``c``, seed by seed over the draws both ran (the same worlds and the same
    loop seeds), bootstrapped over those seeds."""
    def by(runs):
        return {(r["seed"], r["loop_draw"]): r["success"][str(c)] for r in runs if str(c) in r["success"]}

    ra, rb = by(a), by(b)
    common = sorted(set(ra) & set(rb))
    seeds = sorted({s for s, _ in common})
    diffs = [statistics.fmean(rb[k] - ra[k] for k in common if k[0] == s) for s in seeds]
    return {"seeds": seeds, "pairs": len(common), "diffs": diffs,
            "perfect": sum(rb[k] == 1.0 for k in common), "perfect_reference": sum(ra[k] == 1.0 for k in common),
            **rio.summarize(diffs)}


def render(record: dict, analysis: str | None = None) -> str:
    settings = record["settings"]
    lines = ["# Maze-LowDim: the world's draw against the loop's draw", "",
             "Generated by `benchmarks/loop_draws.py` from `maze_loop_draws.json`; do not edit by hand. "
             "Each seed's world (exploration data and dynamics fit) is drawn from the seed; draw *k* "
             "(`train.loop_draw=k`, draw 0 the seed's own) keeps that world and redraws the online loop: t_keep, "
             "the planner's noise, the queries and their labels, the dynamics refits and the training starts. "
             "Success is over the 16 evaluation rollouts from the tuning starts (`eval.seed=10000`); "
             "these are tuning seeds, not held out.", "",
             "**Statistics.** *Within-seed std*: the pooled sample standard deviation of the draws of one seed "
             "(the loop's spread on one world). *Between-seed std*: the sample standard deviation of the seeds' "
             "means over their draws. The interval is the "
             f"{rio.STATS_RECORD['interval']} over seeds (the seeds' means resampled; "
             f"{rio.BOOTSTRAP_RESAMPLES:,} resamples, generator seed {rio.BOOTSTRAP_SEED}). *Five runs all at "
             "100 %*: the share of runs at 100 % to the fifth power, the chance that five runs (Table I's five "
             "held-out seeds, each run once) all reach 100 % if each were a run like these, drawn independently.", ""]
    lines += ["## Success by setting", "",
              "| setting | training rollouts | runs | mean over runs | runs at 100 % | five runs all at 100 % | "
              "within-seed std | between-seed std | mean over seeds [95 % interval] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, s in settings.items():
        for c in CHECKPOINTS:
            st = setting_stats(s["runs"], c)
            o = st["over_seeds"]
            ci = "" if o["ci95"] is None else f" [{rio.pct(o['ci95'][0])}, {rio.pct(o['ci95'][1])}]"
            lines.append(f"| {name} | {c} | {st['runs']} | {_pct(st['mean'])} | {st['perfect_runs']} | "
                         f"{_pct(st['five_perfect'])} | {_pct(st['within_seed_std'])} | {_pct(st['between_seed_std'])} | {_pct(o['mean'])}{ci} |")
    lines.append("")
    lines += ["## Each run (success at 18 / 24 / 30 rollouts, %)", ""]
    for name, s in settings.items():
        draws = sorted({r["loop_draw"] for r in s["runs"]})
        seeds = sorted({r["seed"] for r in s["runs"]})
        lines += [f"### {name}", "", "| seed | " + " | ".join(f"draw {d}" for d in draws) + " |",
                  "|---|" + "---|" * len(draws)]
        for seed in seeds:
            got = {r["loop_draw"]: r for r in s["runs"] if r["seed"] == seed}
            lines.append(f"| {seed} | " + " | ".join(
                cell([got[d]["success"].get(str(c)) for c in CHECKPOINTS]) if d in got else "–" for d in draws) + " |")
        commits = sorted({(r.get("commit") or "unknown")[:10] for r in s["runs"]})
        over = sorted({o for r in s["runs"] for o in r["overrides"]})
        lines += ["", f"Settings beside the defaults: {', '.join(f'`{o}`' for o in over) or 'none'}. "
                  f"The runs' commits: {', '.join(f'`{c}`' for c in commits)}. Registered with "
                  f"{rio.provenance_text(s.get('provenance'))}.", ""]
    names = list(settings)
    if len(names) > 1:
        lines += ["## Settings compared seed by seed", "",
                  f"Each setting against **{names[0]}** (or the reference it was registered against, named in "
                  "its row) on the same seeds and loop draws: per seed, the mean "
                  "difference over the draws both ran; the interval is over seeds. *Runs at 100 %*: of the paired "
                  "runs, the setting's and the reference's.", "",
                  "| setting | checkpoint | seeds | runs paired | runs at 100 % (setting / reference) "
                  "| per-seed difference (points) | mean [95 % interval] |",
                  "|---|---|---|---|---|---|---|"]
        for name in names[1:]:
            ref = settings[name].get("reference") or names[0]
            shown = name if ref == names[0] else f"{name} (against **{ref}**)"
            for c in CHECKPOINTS:
                p = paired(settings[ref]["runs"], settings[name]["runs"], c)
                if not p["seeds"]:
                    continue
                ci = "" if p["ci95"] is None else f" [{rio.pct(p['ci95'][0])}, {rio.pct(p['ci95'][1])}]"
                lines.append(f"| {shown} | {c} | {', '.join(map(str, p['seeds']))} | {p['pairs']} | "
                             f"{p['perfect']} / {p['perfect_reference']} | {' / '.join(rio.pct(d) for d in p['diffs'])} | {rio.pct(p['mean'])}{ci} |")
        lines.append("")
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def write_page(record: dict) -> None:
    RESULTS_MD.write_text(render(record, ANALYSIS_MD.read_text() if ANALYSIS_MD.exists() else None))


def final_lines(record: dict) -> list[str]:
    out = []
    for name, s in record["settings"].items():
        st = setting_stats(s["runs"], CHECKPOINTS[-1])
        out.append(f"setting={name!r} runs={st['runs']} seeds={len(st['seed_means'])} "
                   f"success_{CHECKPOINTS[-1]}={_num(st['mean'])} within_seed_std_{CHECKPOINTS[-1]}={_num(st['within_seed_std'])} "
                   f"between_seed_std_{CHECKPOINTS[-1]}={_num(st['between_seed_std'])}")
    return out


def add_runs(record: dict, setting: str, records: list[dict], against: str | None = None) -> dict:
    """Registers ``records`` under ``setting``, replacing its earlier run of the same seed and draw; with
    ``against``, the setting is compared with that registered setting instead of the page's first.

    Raises:
        Refused: the runs of one setting would differ in their settings (beside the seed and the draw), or
            ``against`` is not a registered setting.
    """
    if against is not None and (against == setting or against not in record["settings"]):
        raise rio.Refused(f"--against {against!r}: not another registered setting "
                          f"(registered: {', '.join(map(repr, record['settings']))})")
    s = record["settings"].setdefault(setting, {"runs": []})
    if against is not None:
        s["reference"] = against
    kinds = {tuple(r["overrides"]) for r in [*s["runs"], *records]}
    if len(kinds) > 1:
        raise rio.Refused(f"setting {setting!r} would hold runs of different settings: "
                          + " / ".join(", ".join(k) or "the defaults" for k in sorted(kinds)))
    keep = {(r["seed"], r["loop_draw"]) for r in records}
    s["runs"] = sorted([r for r in s["runs"] if (r["seed"], r["loop_draw"]) not in keep] + records,
                       key=lambda r: (r["seed"], r["loop_draw"]))
    s["provenance"] = rio.provenance()
    return record


def run_draws(setting: str, seeds: list[int], draws: list[int], overrides: list[str], out: Path) -> list[Path]:
    from benchmarks.maze_lowdim_table import compose_mop_rl, run_mop_rl, slug

    dirs = []
    for seed in seeds:
        for d in draws:
            run_dir = out / slug(setting) / f"d{d}" / f"seed{seed}"
            extra = [*overrides, *([f"train.loop_draw={d}"] if d else [])]
            run_mop_rl(compose_mop_rl(seed, list(CHECKPOINTS), extra, run_dir))
            dirs.append(run_dir)
    return dirs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setting", help="the setting's name on the page")
    parser.add_argument("--runs", nargs="+", type=Path, help="finished run folders to register under --setting")
    parser.add_argument("--seeds", nargs="+", type=int, help="tuning seeds to run")
    parser.add_argument("--draws", nargs="+", type=int, default=[0, 1, 2], help="loop draws per seed (0: the seed's own)")
    parser.add_argument("--override", action="append", default=[], help="a recipe override (repeatable)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--against", help="compare --setting with this registered setting (default: the page's first)")
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the results file")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    record = json.loads(RESULTS_JSON.read_text()) if RESULTS_JSON.exists() else {"schema": 1, "settings": {}}
    if args.render:
        write_page(record)
        return
    if not args.setting or bool(args.runs) == bool(args.seeds):
        parser.error("pass --setting with either --runs (register finished folders) or --seeds (run them), or --render")
    if args.seeds:
        rio.check_split(args.seeds)
        if rio.split_of(args.seeds[0]) != "tuning":
            parser.error("loop draws are measured on tuning seeds only")
        if any(d < 0 for d in args.draws):
            parser.error(f"--draws must be >= 0, got {args.draws}")
        args.runs = run_draws(args.setting, args.seeds, args.draws, args.override, args.out)
    if args.against is not None and args.against not in record["settings"]:
        parser.error(f"--against {args.against!r} is not a registered setting")
    record = add_runs(record, args.setting, [record_of(r.resolve()) for r in args.runs], args.against)
    if not args.no_write:
        rio.write_json(RESULTS_JSON, record)
        write_page(record)
    print("\n".join(final_lines(record)), flush=True)


if __name__ == "__main__":
    main()
