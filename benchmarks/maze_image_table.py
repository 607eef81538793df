"""Table II (Maze-Image) of the MoP-RL paper: success over 16 eval rollouts, planning on a video model.

Runs the ``moprl_recipes.mop_rl`` recipe on ``domain=maze_image`` (64 x 64 grayscale frames; the
video-model world and the LSTM reward over its latents) once per seed and evaluates on the true env
after the checkpoints' training rollouts, with the authors' image-maze rule (the final state's RMS
distance to the goal below 0.03). Results go into ``docs/results/maze_image.json`` (one row per
method, its runs kept per seed split) and ``docs/results/maze_image.md`` is written from that file
alone (:func:`render`; the dated analysis in ``benchmarks/analysis/maze_image.md`` is appended).
The seed split, the one-attempt rule for held-out seeds and the command line are Table I's
(``benchmarks/recipe_table.py``).

Usage:
    python benchmarks/maze_image_table.py --seeds 0 --no-write
    # the demo row: model-based D-REX from 10 scripted image demos
    python benchmarks/maze_image_table.py --method "MoP-RL (w/ 10 demos)" --override demos=scripted \\
        --override demos.num=10 --seeds 0
    python benchmarks/maze_image_table.py --seeds 100 --out ~/runs/heldout_image   # a held-out seed, once
    python benchmarks/maze_image_table.py --render
    python benchmarks/maze_image_table.py --coverage   # where random exploration goes, per action hold

Final line: ``image_success_demos=A image_success_nodemos=B training_rollouts=C queries=D split=S``
(each row's mean success at its last checkpoint over the split's seeds; ``training_rollouts`` and
``queries``: the largest over the two rows' runs; a row with no run on the split prints ``nan``).
"""

from __future__ import annotations

import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import maze_lowdim_table as tbl  # noqa: E402
from benchmarks import results_io as rio  # noqa: E402
from benchmarks.maze_lowdim_sections import _pct, split_runs  # noqa: E402
from benchmarks.recipe_table import TableSpec, table_main  # noqa: E402

RESULTS_JSON = ROOT / "docs" / "results" / "maze_image.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_image.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_image.md"
SCRIPT = "benchmarks/maze_image_table.py"
NODEMOS = "MoP-RL (w/o demos)"
DEMOS = "MoP-RL (w/ 10 demos)"
DEFAULT_CHECKPOINTS = [18]
DEFAULT_OUT = Path.home() / "runs" / "table2"
#: what every run of the table gets before ``--override``'s: the image domain (its video-model world and
#: sequence reward are the domain's defaults)
BASE_OVERRIDES = ["domain=maze_image"]
#: Table II of the paper: success after 2,000 unsupervised and 800 training rollouts with 1,000 queries
PAPER = {NODEMOS: {800: 0.25}, DEMOS: {800: 0.688}}
PAGE = {
    "title": "# Maze-Image: Table II",
    "table": "Table II",
    "written_by": "`benchmarks/maze_image_table.py` from [`maze_image.json`](maze_image.json)",
    "plot": False,
}


def empty_table() -> dict:
    """A results file with no rows: the task, the split, the statistics and the paper's figures."""
    return {
        "schema": 2,
        "about": {"task": "Maze-Image (Table II)", "eval_rollouts": 16,
                  "success": "the final state's RMS distance to the goal is below 0.03 (the authors' image-maze "
                             "rule; the agent sees only 64 x 64 grayscale frames)",
                  "paper_source": "Table II of the MoP-RL paper, after 2,000 unsupervised and 800 training "
                                  "rollouts with 1,000 queries (its PEBBLE row, 0 % after 3,300 training rollouts, "
                                  "is not rerun here)"},
        "split": rio.SPLIT_RECORD,
        "stats": rio.STATS_RECORD,
        "paper": {m: {str(c): v for c, v in p.items()} for m, p in PAPER.items()},
        "rows": {},
    }


def paper_section(table: dict) -> list[str]:
    """The paper's Table II figures, with the budget they were measured at."""
    lines = ["## The paper's Table II", "", "| method | training rollouts | success |", "|---|---|---|"]
    for m, p in table["paper"].items():
        for ck, v in p.items():
            lines.append(f"| {m} | {int(ck):,} | {_pct(v)} % |")
    return [*lines, ""]


#: the recipe's timed phases (its ``time/<phase>_s`` scalars), in the order a run meets them
PHASES = ("exploration", "dynamics_fit", "collect", "query", "label", "update", "eval", "checkpoint")


def _scalar_rows(run_dir: Path, name: str) -> list[tuple[int, float]]:
    """``(step, value)`` rows of one scalar over the run's logger folders (a resumed run has several)."""
    rows = []
    for csv in sorted(Path(run_dir).glob(f"logs/*/scalars/{name}.csv")):
        for line in csv.read_text().split():
            step, value = line.split(",")[:2]
            rows.append((int(float(step)), float(value)))
    return rows


def run_record(res: dict, run_dir: Path) -> dict:
    """Table I's per-seed record, with the wall clock per phase (``phase_s``: seconds summed over the run,
    from its ``time/*`` scalars; the dynamics fit only where the run built its world), the planner's
    seconds per real env step while training and the frames decoded per episode."""
    rec = tbl.run_record(res, run_dir)
    logged = {ph: _scalar_rows(run_dir, f"time/{ph}_s") for ph in PHASES}
    rec["phase_s"] = {ph: round(sum(v for _, v in rows), 1) for ph, rows in logged.items() if rows}
    steps = res.get("env_steps_training") or 0
    collect = sum(v for _, v in logged["collect"])
    rec["collect_s_per_step"] = round(collect / steps, 4) if steps else None
    decoded = [v for _, v in _scalar_rows(run_dir, "video/frames_decoded")]
    rec["frames_decoded_per_episode"] = round(statistics.mean(decoded), 1) if decoded else None
    rec["world_built"] = "dynamics_fit" in rec["phase_s"]  # else found: passed as world=, or its seed's cached one
    return rec


def phase_section(table: dict) -> list[str]:
    """Lines of the wall-clock section: each run's seconds per phase, on this machine."""
    body = []
    for m in table["rows"]:
        for split in ("heldout", "tuning"):
            for r in split_runs(table, m, split):
                ph = r.get("phase_s")
                if not ph:
                    continue
                cells = [f"{ph[p]:,.0f}" if p in ph else "–" for p in PHASES]
                per, fd = r.get("collect_s_per_step"), r.get("frames_decoded_per_episode")
                body.append(f"| {m} | {r['seed']} | {' | '.join(cells)} | {'–' if per is None else f'{per:.3f}'} | "
                            f"{'–' if fd is None else f'{fd:,.0f}'} | {'built' if r.get('world_built') else 'reused'} |")
    if not body:
        return []
    return ["## Wall clock per phase", "",
            "Seconds each phase took in all, per run, on the machine its provenance names (a run that reused its "
            "seed's world, cached by an earlier run with the same exploration and dynamics settings, has no "
            "exploration or dynamics fit of its own: *world* says which). *collect* is the real "
            "training rollouts, planning included; *s per step* is that over the real training steps; *frames "
            "decoded* is per training episode (only the kept candidates are decoded).", "",
            "| method | seed | " + " | ".join(PHASES) + " | s per step | frames decoded | world |",
            "|---|---|" + "---|" * len(PHASES) + "---|---|---|", *body, ""]


# ------------------------------------------------------------------------------------------- exploration coverage
COVERAGE_REPEATS = (1, 5, 10, 30)


def measure_coverage(num_trajectories: int = 400, repeats=COVERAGE_REPEATS, seed: int = 0) -> dict:
    """Where uniform random exploration takes the agent on Maze-Image, for each action hold (``action_repeat``).

    The recipe's exploration (:func:`moprl.pretrain.exploration.collect_random`) on the domain's env
    (16 x 16 frames: the frames do not move the agent), read from the true state: the share of
    trajectories that enter the right room (x > 0.1) and that come within 0.1 of the goal, and the share
    of frames in the right room's lower half.
    """
    import torch

    from moprl.domains import make_domain
    from moprl.pretrain.exploration import collect_random

    maze = make_domain("maze_image", image_size=16, stepping="coarse", physics_version=2)  # as the recipe steps it
    goal = torch.tensor(maze.layout.goal)
    rows = []
    for rep in repeats:
        buf, _ = collect_random(lambda: maze.make_env(seed=seed), num_trajectories, seed=seed, action_repeat=rep)
        traj = buf[: len(buf)]["next", "state"].reshape(num_trajectories, -1, 2)
        right = traj[..., 0] > 0.1
        near = (traj - goal).norm(dim=-1) < 0.1
        rows.append({"action_repeat": rep, "trajectories_in_right_room": round(float(right.any(1).float().mean()), 4),
                     "trajectories_near_goal": round(float(near.any(1).float().mean()), 4),
                     "frames_right_room_lower_half": round(float((right & (traj[..., 1] < 0)).float().mean()), 4)})
    return {"num_trajectories": num_trajectories, "seed": seed, "f_max": maze.f_max, "rows": rows,
            "provenance": rio.provenance()}


def coverage_section(table: dict) -> list[str]:
    """Lines of the exploration-coverage section (empty before ``--coverage`` ran)."""
    cov = table.get("coverage")
    if not cov:
        return []
    lines = ["## Where random exploration goes", "",
             f"{cov['num_trajectories']:,} exploration trajectories of uniform random actions (seed {cov['seed']}, "
             f"f_max {cov['f_max']}), each draw held for *action repeat* steps, read from the true state "
             "(`--coverage`). The video model can only predict what its data shows.", "",
             "| action repeat | trajectories entering the right room | trajectories within 0.1 of the goal | "
             "frames in the right room's lower half |", "|---|---|---|---|"]
    for r in cov["rows"]:
        lines.append(f"| {r['action_repeat']} | {_pct(r['trajectories_in_right_room'])} % | "
                     f"{_pct(r['trajectories_near_goal'])} % | {_pct(r['frames_right_room_lower_half'])} % |")
    return [*lines, "", f"Provenance: {rio.provenance_text(cov['provenance'])}.", ""]


def render(table: dict, analysis: str | None = None) -> str:
    """The page, from the results file alone (and the dated analysis, appended as it is)."""
    return tbl.render(table, analysis, {**PAGE, "sections": (phase_section, coverage_section, paper_section)})


def read_analysis() -> str | None:
    return ANALYSIS_MD.read_text() if ANALYSIS_MD.exists() else None


def write_page(table: dict) -> None:
    RESULTS_MD.write_text(render(table, read_analysis()))


def _last(runs: list[dict], key: str) -> list[float]:
    """Each run's ``key`` figure at its last checkpoint."""
    out = []
    for r in runs:
        got = r.get(key) or {}
        if got:
            out.append(float(got[max(got, key=int)]))
    return out


def image_line(table: dict, split: str) -> str:
    """``image_success_demos=... image_success_nodemos=... training_rollouts=... queries=...``."""
    parts, rollouts, queries = [], [], []
    for name, method in (("demos", DEMOS), ("nodemos", NODEMOS)):
        runs = split_runs(table, method, split)
        success = _last(runs, "success")
        parts.append(f"image_success_{name}={statistics.mean(success) if success else math.nan:.3f}")
        rollouts += [max(int(c) for c in r["success"]) for r in runs if r["success"]]
        queries += _last(runs, "queries")
    parts.append(f"training_rollouts={max(rollouts) if rollouts else 'nan'}")
    parts.append(f"queries={int(max(queries)) if queries else 'nan'}")
    return " ".join(parts)


def print_final(table: dict, _method: str, split: str) -> None:
    print(f"{image_line(table, split)} split={split}")


def coverage() -> None:
    """``--coverage``: measures where random exploration goes (:func:`measure_coverage`), into the results file."""
    with rio.locked_json(RESULTS_JSON, empty_table()) as table:
        table["coverage"] = measure_coverage()
        write_page(table)
    for r in table["coverage"]["rows"]:
        print(" ".join(f"{k}={v}" for k, v in r.items()))


SPEC = TableSpec(description=__doc__.splitlines()[0], results_json=RESULTS_JSON, write_page=write_page,
                 empty=empty_table, default_method=NODEMOS, checkpoints=DEFAULT_CHECKPOINTS, out=DEFAULT_OUT,
                 script=SCRIPT, base_overrides=BASE_OVERRIDES, print_final=print_final, record=run_record,
                 actions={"coverage": ("measure where random exploration goes, per action hold, into the "
                                       "results file", coverage)})


def main() -> None:
    table_main(SPEC)


if __name__ == "__main__":
    main()
