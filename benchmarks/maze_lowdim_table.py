"""Reproduces Table I (Maze-LowDim) of the MoP-RL paper: success over 16 eval rollouts.

Runs the ``moprl_recipes.mop_rl`` recipe once per seed with the paper's budget (1000
random exploration trajectories, 60 queries in all) and evaluates on the true
env after 18, 24 and 30 training rollouts. Results go into
``docs/results/maze_lowdim.json`` (one row per method, its runs kept per seed split) and
the page ``docs/results/maze_lowdim.md`` is rendered from that file alone
(:func:`render`; the dated analysis in ``benchmarks/analysis/maze_lowdim.md`` is appended).

Seeds (``benchmarks/results_io.py``): tuning seeds (0-2) are evaluated from
``eval.seed=10000`` and a tuning invocation replaces the row's tuning runs; held-out seeds
(100-104) are evaluated from ``eval.seed=20000``, and every invocation on one appends an
attempt to the row's log (refused for a seed that has one, unless ``--reattempt``).

Usage:
    python benchmarks/maze_lowdim_table.py --seeds 0 1 2
    python benchmarks/maze_lowdim_table.py --seeds 0 --override planner.horizon=20 --no-write
    # Table I "w/ 2 demos": model-based D-REX pre-training; checkpoint 0 is the
    # pre-trained reward alone (evaluated before any query)
    python benchmarks/maze_lowdim_table.py --method "MoP-RL (w/ 2 demos)" \
        --checkpoints 0 10 18 24 30 --override demos=scripted
    # a held-out seed (once; its attempt is logged in the JSON)
    python benchmarks/maze_lowdim_table.py --seeds 100 --out ~/runs/heldout
    # re-read run folders (seeds run elsewhere or in parallel) and rewrite the page
    python benchmarks/maze_lowdim_table.py --seeds 100 --out ~/runs/heldout --collect
    python benchmarks/maze_lowdim_table.py --render   # the page from the committed JSON only (and the
                                                      # final line: held-out seeds where the row has any)

Final line: ``success_18=A success_24=B success_30=C split=S seeds=K,...`` (mean over the
row's seeds of the split: all its reported held-out seeds, or the tuning seeds just run); for
the demo rows ``demo_success_10=A demo_success_18=B ... pretrain_only_success=C split=...``.
"""

from __future__ import annotations

import re
import signal
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402
from benchmarks.maze_lowdim_sections import (  # noqa: E402
    PLOT_NAME,
    extras,
    objective_section,
    plot_env_steps,
    plot_section,
    split_runs,
    table_header,
    table_rows,
)

RESULTS_JSON = ROOT / "docs" / "results" / "maze_lowdim.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_lowdim.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_lowdim.md"
SCRIPT = "benchmarks/maze_lowdim_table.py"
#: the row of the recipe's current Maze-LowDim defaults (frozen 2026-12-25, with independent episode starts):
#: ``--render``'s final line
DEFAULT_METHOD = "MoP-RL (w/o demos, independent episode starts)"
#: a no-demo row's demo row for the final line's ``demo_success_10``, where it is not the row's name with ``w/ 2 demos``
#: (``demos=scripted`` at the same defaults, whose ``demos.in_refit`` the no-demo row's name does not say)
DEMO_ROWS = {"MoP-RL (w/o demos, reward members on every label)": "MoP-RL (w/ 2 demos, D-REX pairs in every refit)"}
DEFAULT_CHECKPOINTS = [18, 24, 30]
DEFAULT_OUT = Path.home() / "runs" / "table1"
#: Table I of the paper (success rates); a new results file starts with them, the page reads them from the file.
PAPER = {
    "MoP-RL (w/o demos)": {18: 0.0, 24: 0.563, 30: 1.0},
    "MoP-RL (w/ 2 demos)": {18: 1.0, 24: 1.0, 30: 1.0},
    "PEBBLE": {50: 0.063, 100: 0.813, 200: 1.0},
}


def empty_table() -> dict:
    """A results file with no rows: the task, the split, the statistics and the paper's figures."""
    return {
        "schema": 2,
        "about": {"task": "Maze-LowDim (Table I)", "eval_rollouts": 16,
                  "success": "the final state's RMS distance to the goal is below 0.05",
                  "paper_source": "Table I of the MoP-RL paper"},
        "split": rio.SPLIT_RECORD,
        "stats": rio.STATS_RECORD,
        "paper": {m: {str(c): v for c, v in p.items()} for m, p in PAPER.items()},
        "rows": {},
    }


def final_line(method: str, means: dict[str, float]) -> str:
    """``success_18=...`` (``demo_success_...`` for demo rows; checkpoint 0 is ``pretrain_only_success``)."""
    prefix = "demo_success" if "w/ " in method and "demo" in method else "success"
    parts = [f"{prefix}_{c}={m:.3f}" for c, m in means.items() if c != "0"]
    if "0" in means:
        parts.append(f"pretrain_only_success={means['0']:.3f}")
    return " ".join(parts)


def slug(method: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", method).strip("_")


# ------------------------------------------------------------------------------------------- per-seed records


def run_record(res: dict, run_dir: Path) -> dict:
    """One MoP-RL run's figures at each evaluation, from its ``results.json``."""
    return rio.run_record(res, run_dir, ("train", "max_queries"), "budget/queries_asked",
                          env_steps_before=res["env_steps_exploration"])


def tuning_set(records: list[dict], checkpoints: list[int], command: str, settings: str, prov: dict,
               wall_clock_s_per_seed: float | None) -> dict:
    """A row's tuning runs (replacing the earlier ones)."""
    records = sorted(records, key=lambda r: r["seed"])
    return {
        "label": rio.split_label("tuning", [r["seed"] for r in records], rio.TUNING_EVAL_SEED),
        "seeds": [r["seed"] for r in records],
        "eval_seed": rio.TUNING_EVAL_SEED,
        "checkpoints": checkpoints,
        "runs": records,
        "wall_clock_s_per_seed": wall_clock_s_per_seed,
        "command": command,
        "settings": settings,
        "provenance": prov,
    }


# ------------------------------------------------------------------------------------------- the page


def paper_of(paper: dict, method: str) -> dict:
    """The paper's figures for a row: its own name, or the Table I row it is a variant of
    (``"MoP-RL (w/o demos, iCEM)"`` -> ``"MoP-RL (w/o demos)"``)."""
    return paper.get(method) or paper.get(re.sub(r", [^()]*\)$", ")", method), {})


def _duration(s: float | None) -> str:
    return "–" if s is None else f"{s:.0f} s"


#: What the Table I page says of itself; another table's page (``benchmarks/maze_image_table.py``) passes its own.
PAGE = {
    "title": "# Maze-LowDim: Table I",
    "table": "Table I",
    "written_by": "`benchmarks/maze_lowdim_table.py` (MoP-RL rows) and `benchmarks/pebble_table.py` (PEBBLE rows) "
                  "from [`maze_lowdim.json`](maze_lowdim.json)",
    "plot": True,
    "sections": (),  # functions table -> lines, appended after the tuning rows
}


def render(table: dict, analysis: str | None = None, page: dict | None = None) -> str:
    """The page, from the results file alone (and the dated analysis, appended as it is); ``page``: what
    the page says of itself (:data:`PAGE`)."""
    page = page or PAGE
    about, split, stats, paper = table["about"], table["split"], table["stats"], table["paper"]
    tun, held = split["tuning"], split["heldout"]
    rows = table["rows"]
    lines = [
        page["title"],
        "",
        f"Written by {page['written_by']}, committed beside this page: every figure below is in "
        "that file, and a run or a `--collect` rewrites the page from it. Success is the share of "
        f"{about['eval_rollouts']} evaluation rollouts on the true MuJoCo env in which {about['success']}. "
        f"The paper's figures: {about['paper_source']}.",
        "",
        f"**Seeds.** Tuning seeds {', '.join(map(str, tun['seeds']))} are evaluated from `eval.seed={tun['eval_seed']}`; "
        "the defaults were tuned on them, so their rows are not held out. Held-out seeds "
        f"{', '.join(map(str, held['seeds']))} are evaluated from `eval.seed={held['eval_seed']}` and run once each "
        "with the row's frozen config. Every attempt is logged in the JSON and none is dropped; a seed's first "
        "finished attempt is the one reported.",
        "",
        f"**Statistics over seeds.** Mean ± {stats['std']}, and the {stats['interval']} "
        f"({stats['resamples']:,} resamples, generator seed {stats['seed']}). A difference between two rows is "
        "within noise when it is smaller than the larger of their intervals' half-widths. One seed gives neither.",
        "",
        "## Held-out seeds (frozen config)",
        "",
    ]
    reported = {m: rio.reported_attempts(r.get("heldout")) for m, r in rows.items()}
    if any(reported.values()):
        lines += table_header()
        for m, rep in reported.items():
            if rep:
                lines += table_rows(m, rows[m], {}, [a["result"] for a in rep.values()], paper_of(paper, m), stats)
        lines.append("")
    else:
        lines += ["No held-out seed has finished yet.", ""]
    missing = [m for m in paper if not reported.get(m)]
    if missing:
        lines += [f"{page['table']} rows with no finished held-out seed yet: " + ", ".join(missing) + ".", ""]
    attempts = [(m, a) for m, r in rows.items() for a in (r.get("heldout") or {}).get("attempts", [])]
    if attempts:
        lines += ["### Held-out attempts", "",
                  "Every attempt, in the order made. *reported*: the seed's first finished attempt, the one in the "
                  "table above.", "",
                  "| method | seed | attempt | status | reported | started | wall clock | commit | config hash | "
                  "logged by | run folder |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, a in attempts:
            rep = reported[m].get(int(a["seed"]))
            is_rep = rep is not None and int(rep["attempt"]) == int(a["attempt"])
            commit = "unknown" if not a.get("commit") else f"`{a['commit'][:10]}`" + (" (dirty)" if a.get("dirty") else "")
            lines.append(f"| {m} | {a['seed']} | {a['attempt']} | {a['status']} | {'yes' if is_rep else 'no'} | "
                         f"{a.get('started') or 'unknown'} | {_duration(a.get('wall_clock_s'))} | {commit} | "
                         f"{a.get('config_hash') or 'unknown'} | {a.get('logged_by', 'run')} | `{a['run_dir']}` |")
        lines += ["", "Frozen configs and provenance:", ""]
        for m, r in rows.items():
            h = r.get("heldout") or {}
            if not h.get("attempts"):
                continue
            fz = h.get("frozen") or {}
            lines.append(f"- **{m}**: checkpoints {fz.get('checkpoints')}, overrides "
                         f"{', '.join(f'`{o}`' for o in fz.get('overrides', [])) or 'none (recipe defaults)'}.")
            for a in h["attempts"]:
                err = f" Error: {a['error']}" if a.get("error") else ""
                lines.append(f"    - seed {a['seed']}, attempt {a['attempt']}: `{a.get('command')}`; "
                             f"{rio.provenance_text({**a, 'date': a.get('started')})}.{err}")
        lines.append("")
    lines += objective_section(table)
    if page["plot"]:
        lines += plot_section(table)
    lines += ["## Tuning seeds (not held out)", ""]
    tuned = {m: r for m, r in rows.items() if r.get("tuning")}
    for title, names in (("", [m for m in tuned if m in paper]),
                         ("### Ablations on the tuning seeds", [m for m in tuned if m not in paper])):
        if not names:
            continue
        if title:
            lines += [title, ""]
        lines += table_header()
        for m in names:
            t = tuned[m]["tuning"]
            lines += table_rows(m, tuned[m], t, t["runs"], paper_of(paper, m), stats)
        lines.append("")
    if tuned:
        lines += ["### Provenance of the tuning rows", ""]
        for m, r in tuned.items():
            t = r["tuning"]
            wall = t.get("wall_clock_s_per_seed")
            lines.append(f"- **{m}** ({t['label']}): `{t['command']}`; {rio.provenance_text(t.get('provenance'))}; "
                         f"wall clock per seed {_duration(wall)}, start to finish. Settings: {t['settings']}")
        lines.append("")
    for section in page.get("sections", ()):  # another table's own sections, after the tuning rows
        lines += section(table)
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def read_analysis() -> str | None:
    return ANALYSIS_MD.read_text() if ANALYSIS_MD.exists() else None


def write_page(table: dict) -> None:
    RESULTS_MD.write_text(render(table, read_analysis()))
    plot_env_steps(table, RESULTS_MD.parent / PLOT_NAME)


# ------------------------------------------------------------------------------------------- running and collecting


def row_of(table: dict, method: str, kind: str) -> dict:
    row = table["rows"].setdefault(method, {"kind": kind, "tuning": None, "heldout": None})
    if row.get("heldout") is None:
        row["heldout"] = {"frozen": None, "attempts": []}
    return row


def heldout_run(method: str, kind: str, seed: int, out_root: Path, frozen: dict, reattempt: bool,
                compose: Callable[[int, Path], object], run: Callable[[object], dict],
                record: Callable[[dict, Path], dict], results_json: Path = RESULTS_JSON,
                write: Callable[[dict], None] | None = None, empty: Callable[[], dict] = empty_table) -> dict:
    """One held-out seed, logged as an attempt: ``running`` before it starts, then ``finished`` or ``failed``.

    Args:
        compose: ``(seed, run_dir) -> cfg`` (checked against the split before anything runs).
        run: ``cfg -> results`` (the recipe).
        record: ``(results, run_dir) -> per-seed record``.
        write: ``table -> None``, the page writer (called with the updated results file).
        empty: a new results file's contents (Table I's, or another table's).

    Returns:
        The attempt record.
    """
    prov = rio.provenance()
    with rio.locked_json(results_json, empty()) as table:
        heldout = row_of(table, method, kind)["heldout"]
        n = len(rio.attempts_of(heldout, seed)) + 1
        run_dir = rio.attempt_run_dir(out_root, seed, n).absolute()
        cfg = compose(seed, run_dir)
        rio.check_split([seed], cfg.eval.seed)
        rio.check_fresh(run_dir)
        rio.begin_attempt(heldout, seed, run_dir, frozen, prov, reattempt=reattempt)
        if write:
            write(table)
    previous = signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a kill is logged as a failed attempt
    try:
        res = run(cfg)
    except BaseException as e:
        with rio.locked_json(results_json) as table:
            rec = rio.end_attempt(rio.find_attempt(table["rows"][method]["heldout"], seed, n), "failed",
                                  error=f"{type(e).__name__}: {e}"[:500])
            if write:
                write(table)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    checkpoints = frozen["checkpoints"]
    with rio.locked_json(results_json) as table:
        rec = rio.find_attempt(table["rows"][method]["heldout"], seed, n)
        status = "finished" if rio.complete(res, checkpoints) else "failed"
        rio.end_attempt(rec, status, result=record(res, run_dir),
                        error=None if status == "finished" else "the run ended without every evaluation")
        if write:
            write(table)
    return rec


def heldout_collect(method: str, kind: str, seeds: list[int], run_dirs: list[Path] | None, out_root: Path,
                    frozen: dict, reattempt: bool, record: Callable[[dict, Path], dict],
                    results_json: Path = RESULTS_JSON, write: Callable[[dict], None] | None = None,
                    empty: Callable[[], dict] = empty_table) -> dict:
    """``--collect`` on held-out seeds: refreshes each seed's logged attempts from their run folders, and
    registers a folder no attempt names (``run_dirs``, or ``out_root/seed<k>`` for a seed with no attempt)."""
    prov = rio.provenance()
    with rio.locked_json(results_json, empty()) as table:
        heldout = row_of(table, method, kind)["heldout"]
        if run_dirs:
            for d in run_dirs:
                rio.collect_attempt(heldout, d, record, frozen["checkpoints"], frozen, prov, reattempt=reattempt)
        else:
            for seed in seeds:
                logged = rio.attempts_of(heldout, seed)
                for a in logged:
                    rio.refresh_attempt(a, record, frozen["checkpoints"])
                if not logged:
                    rio.collect_attempt(heldout, rio.attempt_run_dir(out_root, seed, 1), record,
                                        frozen["checkpoints"], frozen, prov, reattempt=reattempt)
        if write:
            write(table)
        return table


def collect_tuning(run_dirs: list[Path], record: Callable[[dict, Path], dict]) -> list[dict]:
    """``--collect`` on tuning seeds: one record per run folder (its wall clock from the folder: first logger
    folder to the last write of results.json, so a resumed run counts its pauses), split-checked."""
    records = []
    for run_dir in run_dirs:
        res = rio.read_results(run_dir)
        start, end = rio.run_span(run_dir, res)
        rec = record(res, run_dir)
        if start is not None and end is not None:
            rec["wall_clock_s"] = end - start
        rio.check_split([rec["seed"]], rec["eval_seed"])
        records.append(rec)
    return sorted(records, key=lambda r: r["seed"])


def split_means(table: dict, method: str, split: str) -> tuple[dict[str, float], list[int]]:
    """Per checkpoint, the mean success over the row's seeds of ``split`` (held-out: the reported attempts)."""
    runs = split_runs(table, method, split)
    cks = sorted({int(c) for r in runs for c in r["success"]})
    means = {str(c): statistics.mean(r["success"][str(c)] for r in runs if str(c) in r["success"]) for c in cks}
    return means, [r["seed"] for r in runs]


def print_final(table: dict, method: str, split: str, line: Callable[[str, dict], str] = final_line) -> None:
    means, seeds = split_means(table, method, split)
    if not seeds:
        print(f"no finished {split} seed for {method} yet")
        return
    more = extras(table, method, split, DEMO_ROWS.get(method)) if line is final_line else ""
    print(f"{line(method, means)}{more} split={split} seeds={','.join(map(str, seeds))}")


def print_seed(record: dict, checkpoints: list[int], prefix: str = "success") -> None:
    print(f"seed={record['seed']} " + " ".join(
        f"{prefix}_{c}={record['success'][str(c)]:.3f}" for c in checkpoints if str(c) in record["success"])
        + f" wall_s={float('nan') if record.get('wall_clock_s') is None else record['wall_clock_s']:.0f}"
        + f" config_hash={record.get('config_hash')}", flush=True)


def compose_mop_rl(seed: int, checkpoints: list[int], overrides: list[str], run_dir: Path):
    """The recipe's config for one seed, evaluated from its split's ``eval.seed``.

    Checkpoint 0 means an evaluation before the first training rollout
    (``eval.at_start``): with demos, the D-REX pre-trained reward alone.
    """
    from hydra import compose, initialize_config_dir

    from moprl_recipes.factories import validate_mop_rl

    later = [c for c in checkpoints if c > 0]
    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        cfg = compose("mop_rl", overrides=[
            f"seed={seed}",
            f"train.num_episodes={max(checkpoints)}",
            f"eval.episodes=[{','.join(map(str, later))}]",
            f"eval.at_start={str(0 in checkpoints).lower()}",
            f"eval.seed={rio.eval_seed_for(seed)}",
            f"run_dir={run_dir}",
            "logger=csv",
            "threads=1",  # seeds usually run as parallel processes on the 2 cores
            *overrides,
        ])
    validate_mop_rl(cfg)  # a config error stops here, before a held-out attempt is logged
    return cfg


def run_mop_rl(cfg) -> dict:
    from moprl_recipes.mop_rl.main import run

    return run(cfg)


def main() -> None:
    from benchmarks.recipe_table import TableSpec, table_main

    table_main(TableSpec(description=__doc__.splitlines()[0], results_json=RESULTS_JSON, write_page=write_page,
                         empty=empty_table, default_method=DEFAULT_METHOD, checkpoints=DEFAULT_CHECKPOINTS,
                         out=DEFAULT_OUT, script=SCRIPT))


if __name__ == "__main__":
    main()
