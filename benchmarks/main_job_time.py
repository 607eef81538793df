"""The README's main job, timed from the command to its final line, phase by phase (#22's three-minute goal).

Runs ``bash scripts/main.sh`` (MoP-RL on Maze-LowDim with the default config) in a fresh run folder
and a fresh worlds folder, so that it explores and fits as a new user's first run does, and times the
wall clock from starting the command to the final line on its stdout. The phases come from the run's
own records: exploration and the dynamics fit from its world's ``world.json``, the evaluations from
``results.json``'s history, the training episodes as the rest of the recipe's wall clock, and start-up
(environment check, imports, config) as what the command took beyond the recipe.

The machine must be idle for the figure to mean anything: the script refuses to start while the
1-minute load average is above ``--max-load`` (the load before and after is recorded either way).

Usage:
    python benchmarks/main_job_time.py --write            # times it, writes the JSON and the docs section
    python benchmarks/main_job_time.py --render           # rewrites the docs section from the JSON

Final line: ``total_s=… goal_s=180 met=… success_rate=…``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import results_io as rio  # noqa: E402
from benchmarks.doc_sections import write_section  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "main_job_time.json"
PAGES = (ROOT / "docs" / "benchmarks.md",)
SECTION = "main_job_time"
GOAL_S = 180.0


def phases(run_dir: Path, recipe_s: float, total_s: float) -> dict[str, float]:
    """Seconds per phase from the run's ``results.json`` and its world's ``world.json``."""
    res = json.loads((run_dir / "results.json").read_text())
    world = json.loads((Path(res["world"]) / "world.json").read_text())
    m = world.get("metrics", {})
    evals = sum(float(h.get("time/eval_s", 0.0)) for h in res.get("history", []))
    explore, fit = float(m.get("time/exploration_s", 0.0)), float(m.get("time/dynamics_fit_s", 0.0))
    return {"start-up (env check, imports, config)": total_s - recipe_s, "exploration": explore,
            "dynamics fit": fit, "evaluations": evals,
            "training episodes and the rest": recipe_s - explore - fit - evals}


def time_main_job(overrides: list[str]) -> dict:
    """Runs the main job once in fresh folders; returns the record (total, phases, final line)."""
    with tempfile.TemporaryDirectory(prefix="main_job_time-") as tmp:
        run_dir = Path(tmp) / "run"
        cmd = ["bash", "scripts/main.sh", f"run_dir={run_dir}", f"worlds_dir={Path(tmp) / 'worlds'}", *overrides]
        load_before = os.getloadavg()
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        final, total = None, None
        for line in proc.stdout:
            if "success_rate=" in line:
                final, total = line.strip(), time.perf_counter() - t0
        rc = proc.wait()
        if rc != 0 or final is None:
            raise SystemExit(f"the main job failed (exit {rc}): {' '.join(cmd)}")
        res = json.loads((run_dir / "results.json").read_text())
        return {"command": " ".join(cmd[:2] + overrides), "total_s": total, "final_line": final,
                "success_rate": res["eval/success_rate"], "seed": res["seed"], "config_hash": res["config_hash"],
                "recipe_wall_clock_s": res["wall_clock_s"], "phases": phases(run_dir, res["wall_clock_s"], total),
                "env_steps": res["env_steps"], "load_before": list(load_before), "load_after": list(os.getloadavg()),
                "cpu_count": os.cpu_count()}


def render(record: dict) -> str:
    """The docs section, from the JSON alone."""
    r = record["run"]
    met = r["total_s"] <= record["goal_s"]
    lines = [f"`python benchmarks/main_job_time.py --write` ({rio.provenance_text(record.get('provenance'))}; "
             f"1-minute load {r['load_before'][0]:.2f} before the run). "
             f"`{r['command']}` (seed {r['seed']}, config `{r['config_hash']}`) in fresh run and worlds folders:",
             "", "| phase | seconds | share |", "|---|---|---|"]
    for name, s in r["phases"].items():
        lines.append(f"| {name} | {s:.1f} | {100 * s / r['total_s']:.0f} % |")
    lines += [f"| **command to final line** | **{r['total_s']:.1f}** | 100 % |", "",
              f"Goal ≤ {record['goal_s']:.0f} s: **{'met' if met else 'not met'}**"
              + ("" if met else f" (over by {r['total_s'] - record['goal_s']:.1f} s)") + f". Final line: `{r['final_line']}`."]
    return "\n".join(lines)


def final_line(record: dict) -> str:
    r = record["run"]
    return (f"total_s={r['total_s']:.1f} goal_s={record['goal_s']:.0f} met={r['total_s'] <= record['goal_s']} "
            f"success_rate={r['success_rate']:.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--write", action="store_true", help="write the JSON and the docs section")
    p.add_argument("--render", action="store_true", help="only rewrite the docs section from the committed JSON")
    p.add_argument("--max-load", type=float, default=0.5, help="refuse to start above this 1-minute load average")
    p.add_argument("overrides", nargs="*", help="hydra overrides for the main job (none: the README's command)")
    args = p.parse_args()
    if args.render:
        record = json.loads(RESULTS.read_text())
    else:
        load = os.getloadavg()[0]
        if load > args.max_load:
            raise SystemExit(f"the machine is busy (1-minute load {load:.2f} > --max-load {args.max_load}); "
                             "a timing now would measure the other jobs too")
        record = {"goal_s": GOAL_S, "run": time_main_job(args.overrides), "provenance": rio.provenance()}
        if args.write:
            rio.write_json(RESULTS, record)
    if args.write or args.render:
        body = render(record)
        for page in PAGES:
            write_section(page, SECTION, body)
    print(final_line(record))


if __name__ == "__main__":
    main()
