"""Where a Maze-LowDim run asked its queries, beside its success: a diagnostic over finished run folders.

A run's learned reward knows only what its labels compared. For each finished MoP-RL run folder on a
maze domain, the run's answered online queries (its ``preferences/`` dataset; D-REX pairs left out) are
placed on the run's own layout (the user's goal and the rooms of the cost, from the domain object):

* ``goal_room_starts``: the share of queries whose start state (the state at ``t_keep`` the candidates
  were planned from) lies in the goal's room;
* ``near_goal_states``: the share of all queried states within ``--radius`` (RMS over the coordinates,
  default 0.1: twice the success rule's bound) of the goal;
* ``success``: the run's own final evaluation (``eval/success_rate`` in its ``results.json``).

Nothing is trained or planned; it reads files. Runs are grouped by the folder their seed folder sits in
(``<out>/<setting>/d<k>/seed<s>``, as ``loop_draws.py`` writes them), and the page sets the runs at 100 %
beside the others. It describes; it does not say which way the cause runs (a reward that leads nowhere
also keeps the rollouts, hence the queries, away from the goal).

Usage:
    python benchmarks/query_coverage.py RUN_DIR [RUN_DIR ...] [--add] [--no-write]
    python benchmarks/query_coverage.py --render      # the page from the committed JSON only

Writes ``docs/results/maze_query_coverage.json`` and its page ``docs/results/maze_query_coverage.md``
(the dated analysis in ``benchmarks/analysis/maze_query_coverage.md`` appended). Final line:
``runs=N solved=K near_goal_states_solved=… goal_room_starts_solved=… partly=… … failed=… …``.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "maze_query_coverage.json"
SCRIPT = "benchmarks/query_coverage.py"
DEFAULT_RADIUS = 0.1


def coverage_of(run_dir: Path, radius: float = DEFAULT_RADIUS) -> dict:
    """One finished run's query coverage (see the module docstring) and its success."""
    import torch
    from omegaconf import OmegaConf

    from moprl import keys
    from moprl.preferences.dataset import PreferenceDataset
    from moprl_recipes.domain_config import make_domain

    cfg = OmegaConf.load(run_dir / "config.yaml")
    layout = getattr(make_domain(cfg), "layout", None)
    if layout is None or not hasattr(layout, "room") or OmegaConf.select(cfg, "domain.env.from_pixels", default=False):
        raise ValueError(f"{run_dir}: domain {cfg.domain.name!r} is not a low-dimensional maze; the coverage reads "
                         "positions")
    if not (run_dir / "preferences").is_dir():
        raise ValueError(f"{run_dir}: no preferences/ folder (not a MoP-RL run folder)")
    pairs = PreferenceDataset(run_dir / "preferences").as_tensordict(sources=["synthetic", "human"],
                                                                      answered_only=True)
    if pairs.batch_size[0] == 0:
        raise ValueError(f"{run_dir}: no answered online query")
    goal = torch.tensor(layout.goal, dtype=torch.float32)
    states = pairs.get(keys.OBS).reshape(-1, 2).float()
    near = (((states - goal) ** 2).mean(-1).sqrt() < radius).float().mean().item()
    starts = pairs.get(keys.START_OBS)[:, 0].float()
    room = layout.room(layout.goal)
    in_room = statistics.mean(float(layout.room(tuple(s.tolist())) == room) for s in starts)
    result = json.loads((run_dir / "results.json").read_text())
    return {"run_dir": str(run_dir), "setting": run_dir.parents[1].name, "seed": int(cfg.seed),
            "loop_draw": int(result.get("loop_draw") or 0), "config_hash": result.get("config_hash"),
            "success": float(result["eval/success_rate"]), "queries": int(pairs.batch_size[0]),
            "goal_room_starts": in_room, "near_goal_states": near, "radius": radius}


#: the page's groups of runs by their success: name -> test
GROUPS = {"solved": lambda v: v >= 1.0, "partly": lambda v: 0.0 < v < 1.0, "failed": lambda v: v <= 0.0}


def summary(runs: list[dict]) -> dict:
    """Per group of :data:`GROUPS` (at 100 %, in between, at 0 %): its runs and the mean of each share
    (``None`` where the group is empty)."""
    out: dict = {"runs": len(runs)}
    for name, test in GROUPS.items():
        group = [r for r in runs if test(r["success"])]
        out[name] = len(group)
        for what in ("near_goal_states", "goal_room_starts"):
            out[f"{what}_{name}"] = statistics.mean(r[what] for r in group) if group else None
    return out


def _pct(v: float | None) -> str:
    return "–" if v is None else rio.pct(v)  # Table I's rounding: half up


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from the results file alone (the dated ``analysis`` appended as it is)."""
    runs = sorted(record["runs"], key=lambda r: (r["setting"], r["seed"], r["loop_draw"]))
    s = summary(runs)
    name = record.get("file", RESULTS_JSON.name)
    lines = [
        "# Maze-LowDim: where the queries were asked" + ("" if name == RESULTS_JSON.name else f" ({name})"),
        "",
        f"Written by `{SCRIPT}` from `{name}`, committed beside this page; every figure below is in "
        "that file. For each finished run, its answered online queries placed on its own layout: the share whose "
        "start state (the state at `t_keep`, or the seen state a model start planned from) lies in the goal's room, and the share of all queried states within "
        f"{record['radius']} (RMS) of the goal; beside them the run's own success. Nothing is trained or planned. "
        "These are tuning seeds' runs. The figures describe; a reward that leads nowhere also keeps the rollouts, "
        "hence the queries, away from the goal, so they do not say which way the cause runs.",
        "",
        f"Provenance (the latest invocation): {rio.provenance_text(record.get('provenance'))}.",
        "",
        "| setting | seed | success (%) | queries | starts in the goal's room (%) | queried states near the goal (%) |",
        "|---|---|---|---|---|---|",
    ]
    for r in runs:
        draw = f", loop draw {r['loop_draw']}" if r["loop_draw"] else ""
        lines.append(f"| `{r['setting']}` | {r['seed']}{draw} | {_pct(r['success'])} | {r['queries']} "
                     f"| {_pct(r['goal_room_starts'])} | {_pct(r['near_goal_states'])} |")
    lines += ["", "Per group of runs by their success, the mean shares:", "",
              "| runs | how many | starts in the goal's room (%) | queried states near the goal (%) |",
              "|---|---|---|---|"]
    for name, what in (("solved", "at 100 %"), ("partly", "between 0 and 100 %"), ("failed", "at 0 %")):
        lines.append(f"| {what} | {s[name]} | {_pct(s['goal_room_starts_' + name])} "
                     f"| {_pct(s['near_goal_states_' + name])} |")
    text = "\n".join(lines) + "\n"
    return text + ("\n" + analysis.strip("\n") + "\n" if analysis else "")


def write_page(record: dict, out: Path = RESULTS_JSON) -> None:
    """The page beside ``out``, with the dated analysis named after it (``benchmarks/analysis/<stem>.md``)."""
    rio.write_page(record, Path(out), Path(out), render)


def final_line(record: dict) -> str:
    s = summary(record["runs"])
    return f"runs={s['runs']} " + " ".join(
        f"{k}={'nan' if v is None else (v if isinstance(v, int) else f'{v:.3f}')}" for k, v in s.items() if k != "runs")


def main(argv: list[str] | None = None) -> None:
    parser = rio.run_folders_parser(__doc__, "read")
    parser.add_argument("--radius", type=float, default=DEFAULT_RADIUS, help="'near the goal': RMS distance below this")
    parser.add_argument("--results", type=Path, default=RESULTS_JSON, help="the results file (its page beside it)")
    results = parser.parse_known_args(argv)[0].results
    args = rio.parse_run_folders(parser, argv, results, lambda record: write_page(record, results))
    if args is None:
        return
    if not args.radius > 0:
        parser.error(f"--radius must be > 0, got {args.radius}")
    try:
        runs = [coverage_of(run.resolve(), args.radius) for run in args.runs]
    except ValueError as e:
        parser.error(str(e))
    for r in runs:
        print(f"setting={r['setting']} seed={r['seed']} success={r['success']:.3f} goal_room_starts="
              f"{r['goal_room_starts']:.3f} near_goal_states={r['near_goal_states']:.3f}", flush=True)
    if args.no_write:
        print(final_line({"runs": runs}))
        return
    with rio.locked_json(results, {"schema": 1, "radius": args.radius, "runs": []}) as record:
        if not args.add:
            record.update(runs=[], radius=args.radius)
        if record.get("radius", args.radius) != args.radius:
            parser.error(f"{results.name} holds runs at radius {record['radius']}; this invocation asks {args.radius}")
        old = {r["run_dir"]: r for r in record["runs"]}
        old.update({r["run_dir"]: r for r in runs})
        record.update(radius=args.radius, runs=list(old.values()), provenance=rio.provenance())
        if results.name != RESULTS_JSON.name:
            record["file"] = results.name
        write_page(record, results)
    print(final_line(record))


if __name__ == "__main__":
    main()
