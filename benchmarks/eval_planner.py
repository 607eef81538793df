"""Finished MoP-RL runs evaluated again with other evaluation-planner settings, on their trained parts.

For each finished run folder (a ``moprl_recipes.mop_rl`` run on a vector world), the run's final
reward ensemble and final dynamics are planned on again from the run's own evaluation starts (its
``eval.seed``, ``eval.num_rollouts``), once per *variant*: a named set of ``planner.*`` overrides.
Variant ``as_run`` has none and replays the run's own evaluation (its success must equal the run's).
Nothing is trained: a difference between variants is the evaluation planner's alone, on the same
learned reward and dynamics, so it says whether a run fails on its search or on what it learnt.
The ground-truth reward is planned on with the same settings beside it (``oracle``), as a check
that a variant is not worse where the reward is right.

Usage:
    python benchmarks/eval_planner.py RUN_DIR [RUN_DIR ...] \\
        --variant strong=planner.population=200,planner.iterations=10 \\
        --variant to_end=planner.horizon=30,planner.to_episode_end=true [--add]
    python benchmarks/eval_planner.py --render      # the page from the committed JSON only
    python benchmarks/eval_planner.py RUN_DIR ... --variant ... --results docs/results/other.json \
        --loop-draws-setting none                   # another results file (and page) of its own

Writes ``docs/results/maze_eval_planner.json`` and its page ``docs/results/maze_eval_planner.md``
(the dated analysis in ``benchmarks/analysis/maze_eval_planner.md`` appended). One torch thread.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "maze_eval_planner.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_eval_planner.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_eval_planner.md"
LOOP_DRAWS_JSON = ROOT / "docs" / "results" / "maze_loop_draws.json"
LOOP_DRAWS_SETTING = "defaults (refits until episode 10)"
AS_RUN = "as_run"


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``name=key=value,key=value`` -> ``(name, ["key=value", ...])``; every key under ``planner.``."""
    name, sep, rest = text.partition("=")
    overrides = [o for o in rest.split(",") if o] if sep else []
    if not name or not overrides:
        raise ValueError(f"--variant must be NAME=planner.key=value[,planner.key=value...], got {text!r}")
    if name == AS_RUN:
        raise ValueError(f"{AS_RUN!r} is the run's own evaluation; name the variant otherwise")
    for o in overrides:
        key, eq, _ = o.partition("=")
        if not eq or not key.startswith("planner."):
            raise ValueError(f"variant {name!r}: {o!r} is not a planner.key=value override")
    return name, overrides


def with_overrides(cfg, overrides: list[str]):
    """``cfg`` with ``overrides`` (``key=value`` strings, YAML values) merged in, checked like a run's."""
    from omegaconf import OmegaConf

    from moprl_recipes.factories import validate_mop_rl

    out = OmegaConf.merge(cfg, OmegaConf.from_dotlist(overrides))
    validate_mop_rl(out)
    return out


def evaluate_run(run_dir: Path, variants: dict[str, list[str]]) -> dict:
    """Success and return of the learned reward and of the oracle under each variant, on one run."""
    from omegaconf import OmegaConf

    from moprl.algorithms.evaluation import evaluate_policy
    from moprl_recipes import evaluation_tools as E
    from moprl_recipes import factories as F
    from moprl_recipes import latent_world as LW

    cfg = OmegaConf.load(run_dir / "config.yaml")
    if LW.is_latent(cfg):
        raise SystemExit(f"{run_dir}: a video-model run; this benchmark plans on vector worlds only")
    res = rio.read_results(run_dir)
    n, T, eval_seed = int(cfg.eval.num_rollouts), int(cfg.domain.episode_length), int(cfg.eval.seed)
    out: dict = {"run_dir": str(run_dir), "seed": int(cfg.seed), "loop_draw": int(res.get("loop_draw") or 0),
                 "config_hash": res.get("config_hash"), "commit": res.get("commit"), "eval_seed": eval_seed,
                 "eval_rollouts": n, "run_success": res.get("eval/success_rate"), "variants": {}}
    for name, overrides in {AS_RUN: [], **variants}.items():
        vcfg = with_overrides(F.eval_planner_config(cfg), overrides)  # on the run's own evaluation planner
        domain, make_env = F.make_domain(vcfg), F.eval_env_fn(vcfg)
        row: dict = {"overrides": overrides}
        for reward in ("learned", "oracle"):
            t0 = time.perf_counter()
            planner = E.rebuild_planner(vcfg, run_dir, E.oracle_reward(vcfg) if reward == "oracle" else None,
                                        eval_seed=eval_seed)
            stats, _ = evaluate_policy(make_env, planner, n, T, eval_seed, success_fn=domain.success_fn)
            row[reward] = {"success": stats["eval/success_rate"], "return": stats["eval/return"],
                           "wall_clock_s": time.perf_counter() - t0}
        out["variants"][name] = row
    return out


def _pct(x: float | None) -> str:
    return "–" if x is None else rio.pct(x)  # Table I's rounding: half up


def _setting_of(r: dict) -> str:
    """The setting folder a loop-draws run folder sits in (``<out>/<setting>/d<k>/seed<s>``)."""
    return Path(r["run_dir"]).parents[1].name


def _run_name(r: dict, settings: bool = False) -> str:
    """``seed S[, loop draw k]``, after the run's setting folder where a file holds runs of several."""
    draw = f", loop draw {r['loop_draw']}" if r.get("loop_draw") else ""
    return (f"`{_setting_of(r)}`, " if settings else "") + f"seed {r['seed']}{draw}"


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from its results file alone (the dated ``analysis`` appended as it is)."""
    names = [AS_RUN] + [v for v in record["variants"] if v != AS_RUN]
    name = record.get("file", RESULTS_JSON.name)
    lines = [
        "# Maze-LowDim: the evaluation planner on trained runs" + ("" if name == RESULTS_JSON.name else f" ({name})"),
        "",
        f"Written by `benchmarks/eval_planner.py` from `{name}`, committed beside this page; every "
        "figure below is in that file. Each run's final learned reward and final dynamics are planned on again "
        "from the run's own evaluation starts (its `eval.seed`, 16 rollouts), once per variant of the evaluation "
        "planner; nothing is trained. `as_run` replays the run's own evaluation. These are tuning seeds' runs.",
        "",
        f"Provenance (the latest invocation): {rio.provenance_text(record['provenance'])}.",
        "",
        "**Variants** (`planner.*` overrides on the run's config):",
        "",
    ]
    lines += [f"- `{v}`: " + (", ".join(f"`{o}`" for o in record["variants"][v]) or "none (the run's own)")
              for v in names]
    head = " | ".join(f"{v}: learned / oracle" for v in names)
    setting = record.get("loop_draws_setting", LOOP_DRAWS_SETTING)
    earlier = _loop_draws_figures(setting) if setting else None
    if earlier is None:
        lines += ["", "Success (%) of the learned reward / of the ground-truth reward, per run.", "",
                  f"| run | run's success | {head} |", "|---" * (2 + len(names)) + "|"]
    else:
        lines += ["", "Success (%) of the learned reward / of the ground-truth reward, per run. *Loop-draws page*: "
                  f"the same seed and loop draw's figure at 18 rollouts in the setting `{setting}` of "
                  "[the loop-draws page](maze_loop_draws.md) (the same config, trained earlier).", "",
                  f"| run | loop-draws page | run's success | {head} |", "|---" * (3 + len(names)) + "|"]
    several = len({_setting_of(r) for r in record["runs"]}) > 1
    runs = sorted(record["runs"], key=lambda r: (_setting_of(r) if several else "", r["seed"], r.get("loop_draw") or 0))
    for r in runs:
        cells = []
        for v in names:
            row = r["variants"].get(v)
            cells.append("–" if row is None else f"{_pct(row['learned']['success'])} / {_pct(row['oracle']['success'])}")
        before = "" if earlier is None else f" {_pct(earlier.get((r['seed'], r.get('loop_draw') or 0)))} |"
        lines.append(f"| {_run_name(r, several)} |{before} {_pct(r['run_success'])} | " + " | ".join(cells) + " |")
    paired = [(earlier[k], r["run_success"]) for r in runs
              if earlier is not None and (k := (r["seed"], r.get("loop_draw") or 0)) in earlier]
    if paired:
        lines += ["", f"Of the {len(paired)} runs that the loop-draws page also has, {sum(a >= 1.0 for a, _ in paired)} "
                  f"reach 100 % there and {sum(b >= 1.0 for _, b in paired)} here; mean "
                  f"{_pct(sum(a for a, _ in paired) / len(paired))} there, {_pct(sum(b for _, b in paired) / len(paired))} "
                  "here."]
    lines += ["", "Per variant, over the runs it was evaluated on, beside `as_run` on the same runs: the runs at 100 % "
              "(`as_run`'s in brackets) and the largest fall of one run's success from its `as_run` figure (points; "
              "0.0 if none falls).", "",
              "| variant | runs | mean success, learned | runs at 100 %, learned (as_run) | largest fall, learned "
              "| mean success, oracle | largest fall, oracle | planning wall clock per evaluation (s) |",
              "|---|---|---|---|---|---|---|---|"]
    for v in names:
        rows = [r["variants"] for r in runs if v in r["variants"]]
        if not rows:
            continue
        fig = {(who, var): [x[var][who]["success"] for x in rows] for who in ("learned", "oracle") for var in (v, AS_RUN)}
        fall = {who: max([0.0] + [b - a for a, b in zip(fig[who, v], fig[who, AS_RUN], strict=True)])
                for who in ("learned", "oracle")}
        wall = sum(x[v]["learned"]["wall_clock_s"] for x in rows) / len(rows)
        lines.append(f"| `{v}` | {len(rows)} | {_pct(sum(fig['learned', v]) / len(rows))} "
                     f"| {sum(x >= 1.0 for x in fig['learned', v])} ({sum(x >= 1.0 for x in fig['learned', AS_RUN])}) "
                     f"| {_pct(fall['learned'])} | {_pct(sum(fig['oracle', v]) / len(rows))} | {_pct(fall['oracle'])} "
                     f"| {wall:.0f} |")
    text = "\n".join(lines) + "\n"
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def _loop_draws_figures(setting: str) -> dict[tuple[int, int], float]:
    """``(seed, loop draw) -> success at 18`` of ``setting`` on the loop-draws page (empty without its file)."""
    if not LOOP_DRAWS_JSON.exists():
        return {}
    runs = json.loads(LOOP_DRAWS_JSON.read_text())["settings"].get(setting, {}).get("runs", [])
    return {(r["seed"], r["loop_draw"]): r["success"]["18"] for r in runs}


def write_page(record: dict, results: Path | None = None) -> None:
    """The page beside ``results`` (default :data:`RESULTS_JSON`), with the analysis named after it."""
    if results is None or Path(results).resolve() == Path(RESULTS_JSON).resolve():
        md, analysis = RESULTS_MD, ANALYSIS_MD
    else:
        md, analysis = Path(results).with_suffix(".md"), ROOT / "benchmarks" / "analysis" / f"{Path(results).stem}.md"
    md.write_text(render(record, analysis.read_text() if analysis.exists() else None))


def main(argv: list[str] | None = None) -> None:
    parser = rio.run_folders_parser(__doc__, "evaluated")
    parser.add_argument("--variant", action="append", default=[],
                        help="NAME=planner.key=value[,planner.key=value...] (repeatable)")
    parser.add_argument("--results", type=Path, default=None,
                        help=f"the results file (default {RESULTS_JSON}); its page is written beside it")
    parser.add_argument("--loop-draws-setting", default=None,
                        help="a new results file's loop-draws setting shown beside each run ('none': no column; "
                             f"default {LOOP_DRAWS_SETTING!r})")
    results = parser.parse_known_args(argv)[0].results or RESULTS_JSON
    args = rio.parse_run_folders(parser, argv, results, lambda record: write_page(record, results))
    if args is None:
        return
    try:
        variants = dict(parse_variant(v) for v in args.variant)
    except ValueError as e:
        parser.error(str(e))
    if args.add and results.exists():
        _check_names(json.loads(results.read_text()), variants, parser, results)
    t0 = time.perf_counter()
    runs = []
    for run in args.runs:
        r = evaluate_run(run.resolve(), variants)
        runs.append(r)
        print(f"seed={r['seed']} draw={r['loop_draw']} run={r['run_success']:.3f} " + " ".join(
            f"{k}={v['learned']['success']:.3f}/{v['oracle']['success']:.3f}" for k, v in r["variants"].items()),
            flush=True)
    if args.no_write:
        return
    prov = rio.provenance()
    for r in runs:
        r["provenance"] = prov
    # under the file's lock: invocations on other runs may finish at the same time
    setting = args.loop_draws_setting
    fresh = {"schema": 1, "variants": {AS_RUN: []}, "runs": [],
             **({} if setting is None else {"loop_draws_setting": None if setting == "none" else setting})}
    with rio.locked_json(results, fresh) as record:
        if not args.add:
            record.clear()
            record.update(json.loads(json.dumps(fresh)))
        _check_names(record, variants, parser, results)
        record["variants"].update(variants)
        old = {r["run_dir"]: r for r in record["runs"]}
        for r in runs:  # a run evaluated again keeps its other variants' figures
            if r["run_dir"] in old:
                r["variants"] = {**old.pop(r["run_dir"])["variants"], **r["variants"]}
        record["runs"] = list(old.values()) + runs
        record.update(wall_clock_s=time.perf_counter() - t0, provenance=prov)
        if results.name != RESULTS_JSON.name:
            record["file"] = results.name
        write_page(record, results)


def _check_names(record: dict, variants: dict[str, list[str]], parser: argparse.ArgumentParser,
                 results: Path) -> None:
    clash = sorted(k for k, v in variants.items() if record["variants"].get(k, v) != v)
    if clash:
        parser.error(f"variant(s) {clash} already in {results.name} with other overrides")


if __name__ == "__main__":
    main()
