"""Itch: our normalised score at each evaluation of longer runs (more training rollouts and queries).

Reads the ``itch_seed<k>`` run folders that ``benchmarks/state_domains.py --no-write`` wrote with
evaluations along the way (``--itch-override eval.every=K``), and scores every evaluation of ours
against that seed's random-action and oracle references (the oracle plans on the run's final
dynamics, which the loop does not change unless ``train.dynamics_update_every > 0``; the table says
so when it does). The score is ``(ours - random) / (oracle - random)`` of the seed means, as on the
main itch page.

Usage (the page in ``docs/results/itch_budget.md``; its header gives the commands)::

    python benchmarks/state_domains.py --seeds 0 1 2 3 4 5 6 7 --hopper-seeds --pebble-seeds --no-write \\
        --itch-episodes 16 --itch-queries 160 --itch-override eval.every=8 --runs runs/itch_budget
    python benchmarks/itch_budget.py --runs runs/itch_budget --made-by "<the command above>"

Final line: ``itch_normalized_by_episode=E1:A,E2:B,...``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks import results_io as rio  # noqa: E402

OUT = ROOT / "docs" / "results" / "itch_budget.md"


def seed_row(run_dir: Path) -> dict:
    """One seed: its references and ours at every evaluation (``{episode: (return, queries)}``)."""
    for name in ("results.json", "benchmark_result.json"):
        if not (run_dir / name).exists():
            raise SystemExit(f"{run_dir} has no {name}: run benchmarks/state_domains.py on it first")
    results = json.loads((run_dir / "results.json").read_text())
    ref = json.loads((run_dir / "benchmark_result.json").read_text())["result"]
    evals = {int(h["episode"]): (float(h["eval/return"]), int(h["budget/queries_asked"]))
             for h in results["history"] if "eval/return" in h}
    if not evals:
        raise SystemExit(f"{run_dir}/results.json holds no evaluation")
    train = results["config"]["train"]
    return {"seed": int(ref["seed"]), "random": float(ref["random"]), "oracle": float(ref["oracle"]),
            "eval_seed": results["config"].get("eval", {}).get("seed"), "run_dir": str(run_dir),
            "config_hash": results.get("config_hash"), "evals": evals, "refits": int(train.get("dynamics_update_every", 0)),
            "budget": {k: train.get(k) for k in ("num_episodes", "queries_per_episode", "max_queries")},
            "horizon": results["config"].get("domain", {}).get("episode_length"),
            "eval_rollouts": results["config"].get("eval", {}).get("num_rollouts")}


def task_ceiling(rows: list[dict]) -> dict | None:
    """The committed task ceiling (``benchmarks/itch_ceiling.py``) on the rows' eval starts, episode length and
    number of eval rollouts, or ``None`` when the rows do not share them or none was measured."""
    from benchmarks.itch_ceiling import ceiling_for

    keys = {(r.get("eval_seed"), r.get("horizon"), r.get("eval_rollouts")) for r in rows}
    if len(keys) != 1 or None in (key := keys.pop()):
        return None
    return ceiling_for(int(key[0]), int(key[1]), int(key[2]))


def summarise(rows: list[dict], ceiling: dict | None = None) -> dict[int, dict]:
    """Per evaluation episode that every seed reached: the mean of ours and the pooled normalised score
    (and, with the task ``ceiling``, ours as a fraction of its gain over random actions)."""
    episodes = sorted(set.intersection(*(set(r["evals"]) for r in rows)))
    if not episodes:
        raise SystemExit("the seeds share no evaluation episode")
    rand = statistics.mean(r["random"] for r in rows)
    orc = statistics.mean(r["oracle"] for r in rows)
    out = {}
    for e in episodes:
        ours = [r["evals"][e][0] for r in rows]
        out[e] = {"ours_mean": statistics.mean(ours), "ours_std": statistics.pstdev(ours),
                  "queries": max(r["evals"][e][1] for r in rows),
                  "normalized": (statistics.mean(ours) - rand) / (orc - rand)}
        if ceiling is not None:
            out[e]["task_normalized"] = (statistics.mean(ours) - rand) / (ceiling["return"] - rand)
    return out


def build(rows: list[dict], summary: dict[int, dict], runs: Path, made_by: str, prov: dict,
          ceiling: dict | None = None, file: str = "itch_budget.json") -> dict:
    """The page's results file: the per-seed rows, the summary, where the runs are and who made them."""
    eval_seeds = sorted({r["eval_seed"] for r in rows if r.get("eval_seed") is not None})
    return {"file": file, **({"ceiling": ceiling} if ceiling else {}),"seeds": rows, "summary": summary, "runs": str(runs), "made_by": made_by,
            "date": time.strftime("%Y-%m-%d"), "eval_seed": eval_seeds[0] if len(eval_seeds) == 1 else eval_seeds or None,
            "provenance": prov}


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from its results file alone (the dated ``analysis`` appended as it is)."""
    rows, summary = record["seeds"], record["summary"]
    episodes = sorted(summary, key=int)
    seeds = [r["seed"] for r in rows]
    splits = {rio.split_of(s) for s in seeds}
    split = "held-out" if splits == {"heldout"} else "tuning" if splits == {"tuning"} else "mixed"
    eval_seed = record.get("eval_seed")
    made_by = record.get("made_by")
    head = " | ".join(f"ours after {e} ({summary[e]['queries']} queries)" for e in episodes)
    lines = [
        "# Itch: the score along longer runs",
        "",
        f"Written by `benchmarks/itch_budget.py --runs {record['runs']}` on {record['date']} into "
        f"`{record.get('file', 'itch_budget.json')}`, committed beside this page, from {len(rows)} seeds' run folders (each folder's "
        "`config.yaml` holds its full config); every figure below is in that file. The main itch page "
        "(`itch_hopper.md`) scores a shorter budget (its budget line).",
        "",
        f"Provenance: {rio.provenance_text(record.get('provenance'))}.",
        "",
        f"**Seeds: {split}.** Seeds {', '.join(map(str, seeds))}; evaluation starts from "
        + ("`eval.seed` (not recorded in this file)" if eval_seed is None else f"`eval.seed={eval_seed}`")
        + (". The itch defaults were tuned on these seeds, so nothing here is held out." if split == "tuning" else "."),
        "",
        "Budget of the runs (`train.*`): " + ", ".join(f"{k}={v}" for k, v in rows[0]["budget"].items()) + ".",
        "",
        *([f"The runs were made with:\n\n```bash\n{made_by}\n```", ""] if made_by else []),
        f"| seed | random actions | oracle | {head} |",
        "|---|---|---|" + "---|" * len(episodes),
    ]
    for r in rows:
        cells = " | ".join(f"{r['evals'][e][0]:.2f}" for e in episodes)
        lines.append(f"| {r['seed']} | {r['random']:.2f} | {r['oracle']:.2f} | {cells} |")
    mean_cells = " | ".join(f"{summary[e]['ours_mean']:.2f} ± {summary[e]['ours_std']:.2f}" for e in episodes)
    norm_cells = " | ".join(f"**{summary[e]['normalized']:.3f}**" for e in episodes)
    lines += [
        f"| **mean** | {statistics.mean(r['random'] for r in rows):.2f} | "
        f"{statistics.mean(r['oracle'] for r in rows):.2f} | {mean_cells} |",
        f"| **normalised** | | | {norm_cells} |",
        *(["| **ours / ceiling** | | | " + " | ".join(f"**{summary[e]['task_normalized']:.3f}**" for e in episodes)
           + " |"] if record.get("ceiling") else []),
        "",
        *([f"*ours / ceiling* is ours' gain over random actions as a fraction of the task ceiling's "
           f"({record['ceiling']['return']:.2f}, the better of the scripted controller and CEM on the true "
           "simulator on these eval starts: `itch_ceiling.md`), the #25 goal being 0.7 at 8 rollouts.", ""]
          if record.get("ceiling") else []),
        "The mean row gives the mean ± population standard deviation over seeds. The oracle is the same CEM "
        "with the true reward on the run's final learned dynamics"
        + (" (refit online: `train.dynamics_update_every > 0`)." if any(r["refits"] for r in rows)
           else ", which the loop left as the exploration fit made it, so one oracle serves every column."),
        "",
        f"Final line: `{final_line(summary)}`",
        "",
    ]
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def final_line(summary: dict) -> str:
    episodes = sorted(summary, key=int)
    line = "itch_normalized_by_episode=" + ",".join(f"{e}:{summary[e]['normalized']:.3f}" for e in episodes)
    if all("task_normalized" in summary[e] for e in episodes):
        line += " itch_task_normalized_by_episode=" + ",".join(f"{e}:{summary[e]['task_normalized']:.3f}"
                                                                for e in episodes)
    return line


def write_md(rows: list[dict], summary: dict[int, dict], runs: Path, path: Path, made_by: str = "",
             prov: dict | None = None, ceiling: dict | None = None) -> str:
    """Writes the results file beside ``path`` (``.json``) and the page rendered from it; returns the final line."""
    text = json.dumps(build(rows, summary, runs, made_by, prov or rio.provenance(), ceiling,
                            path.with_suffix(".json").name), indent=2) + "\n"
    path.with_suffix(".json").write_text(text)
    record = json.loads(text)
    analysis = ROOT / "benchmarks" / "analysis" / f"{path.stem}.md"
    path.write_text(render(record, analysis.read_text() if analysis.exists() else None))
    return final_line(record["summary"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, required=True, help="a folder of itch_seed<k> run folders")
    p.add_argument("--seeds", type=int, nargs="*", default=None, help="default: every itch_seed<k> folder")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--made-by", default="", help="the command that made the runs, shown on the page")
    args = p.parse_args()
    if args.seeds is None:
        dirs = sorted(args.runs.glob("itch_seed*"), key=lambda d: int(d.name.removeprefix("itch_seed")))
    else:
        dirs = [args.runs / f"itch_seed{s}" for s in args.seeds]
    if not dirs:
        raise SystemExit(f"no itch_seed<k> folders in {args.runs}")
    rows = [seed_row(d) for d in dirs]
    rio.check_split([r["seed"] for r in rows], rows[0].get("eval_seed"))
    ceiling = task_ceiling(rows)
    summary = summarise(rows, ceiling)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    final = write_md(rows, summary, args.runs, args.out, args.made_by, ceiling=ceiling)
    sys.stdout.write(args.out.read_text())
    print(final)


if __name__ == "__main__":
    main()
