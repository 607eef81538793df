"""Reproduces Table I (Maze-LowDim) of the MoP-RL paper: success over 16 eval rollouts.

Runs the ``moprl_recipes.mop_rl`` recipe once per seed with the paper's budget (1000
random exploration trajectories, 60 queries in all) and evaluates on the true
env after 18, 24 and 30 training rollouts. Results are merged into
``docs/results/maze_lowdim.json`` (one entry per method) and rendered as
``docs/results/maze_lowdim.md`` (mean ± std over seeds).

Usage:
    python benchmarks/maze_lowdim_table.py --seeds 0 1 2
    python benchmarks/maze_lowdim_table.py --seeds 0 --override planner.horizon=20
    # Table I "w/ 2 demos": model-based D-REX pre-training; checkpoint 0 is the
    # pre-trained reward alone (evaluated before any query)
    python benchmarks/maze_lowdim_table.py --method "MoP-RL (w/ 2 demos)" \
        --checkpoints 0 10 18 24 30 --override demos=scripted

Final line: ``success_18=A success_24=B success_30=C`` (mean over seeds); for the
demo rows ``demo_success_10=A demo_success_18=B ... pretrain_only_success=C``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
RESULTS_JSON = ROOT / "docs" / "results" / "maze_lowdim.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_lowdim.md"
PAPER = {
    "MoP-RL (w/o demos)": {18: 0.0, 24: 0.563, 30: 1.0},
    "MoP-RL (w/ 2 demos)": {18: 1.0, 24: 1.0, 30: 1.0},
    "PEBBLE": {50: 0.063, 100: 0.813, 200: 1.0},
}


NOTES = [
    "## What mattered (MoP-RL w/o demos)",
    "",
    "Two changes, made together (their separate effects were not measured):",
    "",
    "- **Spreading the 60 labels over 15 episodes** (`train.queries_per_episode=4`; the authors ask 10",
    "  per episode, so their budget is spent after 6). With 10 per episode our seeds reached 87.5 %,",
    "  0 % and 87.5 % at 18 rollouts (58.3 ± 41.2 %): the failed seed's reward, fixed after episode 6,",
    "  had a maximum in the top-left corner and every rollout ended there. Asking fewer pairs per",
    "  episode should let the labels follow the planner (when it heads somewhere wrong, its",
    "  candidates there get asked about). With both changes the same three seeds reach 100 %, 93.8 % and 87.5 %",
    "  at 18 rollouts (same exploration data and dynamics, same labeler).",
    "- **No refit without new labels** (`train.retrain_on_same_labels=false`): once the budget is",
    "  spent, further passes over the same labels only grow the reward's scale and cost time.",
    "- Unchanged from the authors: CEM 5 iterations x 200 x 20 elites, m_keep 10, a 45-pair BALD",
    "  pool, RND weight 0.1, 1000 random exploration trajectories. Ours: horizon 20 (not the whole",
    "  remaining episode), 2x256 nets (not 3x512), coarse stepping.",
    "",
    "## What mattered (MoP-RL w/ 2 demos)",
    "",
    "- **Fine-tuning on the labels alone** (`demos.in_refit=false`, the paper's Algorithm 1) against",
    "  refitting on the labels plus the 600 D-REX pairs: the same mean at 10 rollouts (56.2 % each)",
    "  from the same pre-trained rewards, but on different seeds (81.3 / 87.5 / 0 % against",
    "  12.5 / 68.8 / 87.5 %), and each refit is about 15x cheaper. Three seeds cannot tell the two apart.",
    "- The goal of 100 % by 10 rollouts is not met. The failure at 10 (seed 2, 0 %) is a local optimum:",
    "  every rollout ends against the middle wall, below its opening. By 18 rollouts the labels have",
    "  moved it (93.8 %). Seed 0 dips at 24 (56.3 %) after its budget is spent at episode 15, as in the",
    "  w/o-demos rows; the RND bonus, still updated and still in the evaluation planner's objective, is",
    "  the untested suspect.",
    "",
    "## What mattered (PEBBLE)",
    "",
    "- BPref's settings are tuned for 1000-step episodes and ~1e6 updates; scaled to 30-step episodes",
    "  and ~10k updates (entropy temperature, discount, reward-training floor, 15-step segments; see",
    "  `docs/components/baselines.md`) 1 of 3 seeds reached the goal at 200 rollouts, and with the 60",
    "  labels spread over 100 rollouts (`feedback.feed_every=20`, now the default) 2 of 3.",
    "- With the true reward in the buffer (`benchmarks/pebble_oracle_reward.py`) the same SAC solves",
    "  the maze by 200 rollouts on seeds 0 and 2 (by 50 on seed 2), so the learned reward is the limit",
    "  at 200; SAC alone is not at 100 rollouts on seed 0.",
]


def final_line(method: str, means: dict[str, float]) -> str:
    """``success_18=...`` (``demo_success_...`` for demo rows; checkpoint 0 is ``pretrain_only_success``)."""
    prefix = "demo_success" if "w/ " in method and "demo" in method else "success"
    parts = [f"{prefix}_{c}={m:.3f}" for c, m in means.items() if c != "0"]
    if "0" in means:
        parts.append(f"pretrain_only_success={means['0']:.3f}")
    return " ".join(parts)


def run_seed(seed: int, checkpoints: list[int], overrides: list[str], out_root: Path) -> dict:
    """Runs the recipe for one seed (resuming if its run folder has a checkpoint).

    Checkpoint 0 means an evaluation before the first training rollout
    (``eval.at_start``): with demos, the D-REX pre-trained reward alone.
    """
    from moprl_recipes.mop_rl.main import run

    later = [c for c in checkpoints if c > 0]

    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        cfg = compose(
            "mop_rl",
            overrides=[
                f"seed={seed}",
                f"train.num_episodes={max(checkpoints)}",
                f"eval.episodes=[{','.join(map(str, later))}]",
                f"eval.at_start={str(0 in checkpoints).lower()}",
                f"run_dir={out_root / f'seed{seed}'}",
                "logger=csv",
                "threads=1",  # seeds usually run as parallel processes on the 2 cores
                *overrides,
            ],
        )
    t0 = time.perf_counter()
    res = run(cfg)
    res["wall_clock_this_call_s"] = time.perf_counter() - t0
    return res


def _elapsed(run_dir: Path, res: dict) -> float:
    """Wall clock of a run that may have been resumed: from its first logger folder to results.json."""
    stamps = [time.mktime(time.strptime(p.name.rsplit("__", 1)[-1], "%Y%m%d-%H%M%S"))
              for p in (run_dir / "logs").glob("*__*") if re.search(r"\d{8}-\d{6}$", p.name)]
    if not stamps:
        return float(res["wall_clock_s"])
    return (run_dir / "results.json").stat().st_mtime - min(stamps)


def _load() -> dict:
    return json.loads(RESULTS_JSON.read_text()) if RESULTS_JSON.exists() else {}


def _fmt(vals: list[float]) -> str:
    if not vals:
        return "–"
    m = statistics.mean(vals)
    s = statistics.pstdev(vals) if len(vals) > 1 else 0.0
    return f"{100 * m:.1f} ± {100 * s:.1f} %"


def _queries_by(entry: dict, episodes: int) -> int:
    """Queries asked by ``episodes`` training rollouts (the budget caps it)."""
    per = entry.get("queries_per_episode")
    return entry["queries"] if per is None else min(entry["queries"], per * episodes)


def write_markdown(table: dict) -> None:
    lines = [
        "# Maze-LowDim: Table I",
        "",
        "Success over 16 evaluation rollouts on the true MuJoCo env (RMS distance of the final state to",
        "the goal < 0.05), mean ± std over seeds. Written by `benchmarks/maze_lowdim_table.py`; rerun it",
        "to refresh. The paper's figures are given beside ours.",
        "",
        "| method | training rollouts | queries asked | ours | paper | real env steps (expl. + train) | seeds |",
        "|---|---|---|---|---|---|---|",
    ]
    for method, entry in table.items():
        for ck, vals in sorted(entry["success"].items(), key=lambda kv: int(kv[0])):
            paper = PAPER.get(method, {}).get(int(ck))
            steps = entry.get("env_steps", {}).get(ck)
            label = f"{ck} (pre-training only)" if int(ck) == 0 else ck
            lines.append(
                f"| {method} | {label} | {_queries_by(entry, int(ck))} | {_fmt(vals)} | "
                f"{'–' if paper is None else f'{100 * paper:.1f} %'} | "
                f"{'–' if steps is None else f'{int(steps):,}'} | {len(vals)} |"
            )
    lines += ["", "## Runs", ""]
    for method, entry in table.items():
        lines.append(f"- **{method}**: seeds {entry['seeds']}; command `{entry['command']}`; "
                     f"wall clock per seed {entry['wall_clock_s_per_seed']:.0f} s, start to finish "
                     f"(2-core CPU, {entry['date']}). Settings: {entry['notes']}")
    lines += ["", *NOTES]
    RESULTS_MD.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[18, 24, 30])
    parser.add_argument("--method", default="MoP-RL (w/o demos)")
    parser.add_argument("--override", action="append", default=[], help="a hydra override (repeatable)")
    parser.add_argument("--out", default=str(ROOT / "runs" / "table1"))
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/results alone")
    parser.add_argument("--notes", default=None, help="free text for the Runs section (default: the overrides)")
    parser.add_argument("--collect", action="store_true",
                        help="do not run: read each seed's results.json (e.g. after running seeds in parallel)")
    args = parser.parse_args()
    os.environ.setdefault("WANDB_MODE", "offline")

    per_seed = []
    t0 = time.perf_counter()
    out_root = Path(args.out) / re.sub(r"[^A-Za-z0-9]+", "_", args.method).strip("_")
    for seed in args.seeds:
        if args.collect:
            res = json.loads((out_root / f"seed{seed}" / "results.json").read_text())
            res["wall_clock_this_call_s"] = _elapsed(out_root / f"seed{seed}", res)
        else:
            res = run_seed(seed, args.checkpoints, args.override, out_root)
        per_seed.append(res)
        hist = {h["episode"]: h for h in res["history"]}
        print(f"seed={seed} " + " ".join(
            f"success_{c}={hist[c]['eval/success_rate']:.3f}" for c in args.checkpoints if c in hist)
            + f" wall_s={res['wall_clock_this_call_s']:.0f} queries={res['num_queries']}", flush=True)
    wall = (sum(r["wall_clock_this_call_s"] for r in per_seed) if args.collect
            else time.perf_counter() - t0) / len(args.seeds)
    success = {str(c): [] for c in args.checkpoints}
    env_steps = {}
    for res in per_seed:
        hist = {h["episode"]: h for h in res["history"]}
        for c in args.checkpoints:
            if c in hist:
                success[str(c)].append(hist[c]["eval/success_rate"])
                env_steps[str(c)] = res["env_steps_exploration"] + hist[c]["budget/env_steps"]
    entry = {
        "success": success,
        "env_steps": env_steps,
        "queries": per_seed[0]["config"]["train"]["max_queries"],
        "queries_per_episode": per_seed[0]["config"]["train"]["queries_per_episode"],
        "seeds": args.seeds,
        "wall_clock_s_per_seed": wall,
        "date": time.strftime("%Y-%m-%d"),
        "command": "python benchmarks/maze_lowdim_table.py"
                   + ("" if args.method == "MoP-RL (w/o demos)" else f' --method "{args.method}"')
                   + (" --checkpoints " + " ".join(map(str, args.checkpoints)) if args.checkpoints != [18, 24, 30] else "")
                   + " --seeds " + " ".join(map(str, args.seeds)) + "".join(f" --override {o}" for o in args.override),
        "notes": args.notes or ", ".join(args.override) or "recipe defaults",
    }
    if not args.no_write:
        table = _load()
        table[args.method] = entry
        RESULTS_JSON.parent.mkdir(parents=True, exist_ok=True)
        RESULTS_JSON.write_text(json.dumps(table, indent=2) + "\n")
        write_markdown(table)
    means = {c: statistics.mean(v) if v else float("nan") for c, v in success.items()}
    print(final_line(args.method, means))


if __name__ == "__main__":
    main()
