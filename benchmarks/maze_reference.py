"""Reference figures of the Maze domain: a waypoint controller against random actions.

Runs 16 rollouts of each on the true MuJoCo env and prints their success counts
and mean summed ground-truth cost (the cost of the 30 states reached). With
``--write`` it runs both steppings and writes ``docs/results/maze_reference.json``
and the page ``docs/results/maze_reference.md`` rendered from it (:func:`render`;
the dated analysis in ``benchmarks/analysis/maze_reference.md`` is appended).

Usage:
    python benchmarks/maze_reference.py [--stepping faithful|coarse] [--seed 0]
    python benchmarks/maze_reference.py --write      # both steppings, the results page (seconds)
    python benchmarks/maze_reference.py --render     # the page from the committed JSON only

Expected (paper's spec): about 15/16 and 0/16, with summed costs near 5.45 and 15.2.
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

RESULTS_JSON = ROOT / "docs" / "results" / "maze_reference.json"
RESULTS_MD = ROOT / "docs" / "results" / "maze_reference.md"
ANALYSIS_MD = ROOT / "benchmarks" / "analysis" / "maze_reference.md"
#: The domain spec's reference figures (the paper's authors' controller and random actions, 16 rollouts).
SPEC = {"source": "the domain spec's Maze-LowDim reference figures", "expert_success": 15,
        "random_success": 0, "expert_cost": 5.45, "random_cost": 15.2}


def run(policy_name: str, n: int, seed: int, stepping: str) -> tuple[int, float]:
    import torch
    from torchrl.envs.utils import RandomPolicy

    from moprl import keys
    from moprl.envs import MazeEnv, maze_cost
    from moprl.envs.maze import MazeWaypointController

    successes, costs = 0, []
    for i in range(n):
        env = MazeEnv(seed=seed + i, stepping=stepping)
        torch.manual_seed(seed + i)
        policy = MazeWaypointController() if policy_name == "expert" else RandomPolicy(env.action_spec)
        td = env.rollout(env.horizon, policy)
        states = td.get(keys.NEXT_OBS)
        successes += int(env.success(states[-1]))
        costs.append(float(maze_cost(states).sum()))
    return successes, sum(costs) / len(costs)


def measure(stepping: str, n: int, seed: int) -> dict:
    t0 = time.perf_counter()
    es, ec = run("expert", n, seed, stepping)
    rs, rc = run("random", n, seed, stepping)
    return {"expert_success": es, "random_success": rs, "expert_cost": ec, "random_cost": rc,
            "wall_s": time.perf_counter() - t0}


def render(record: dict, analysis: str | None = None) -> str:
    """The page, from its results file alone (the dated ``analysis`` appended as it is)."""
    n, spec, res = record["rollouts"], record["spec"], record["results"]
    ctrl = record["controller"]
    lines = [
        "# Maze domain: reference figures",
        "",
        f"Written by `{record['provenance']['command']}` on {record['provenance']['date'][:10]} into "
        "`maze_reference.json`, committed beside this page; every figure below is in that file.",
        "",
        f"Provenance: {rio.provenance_text(record['provenance'])}.",
        "",
        f"Seeds {record['seed']}–{record['seed'] + n - 1} (one env and torch seed per rollout), {n} rollouts per "
        "policy on the true MuJoCo env. Success: the final state within the goal radius; cost: the summed "
        "ground-truth cost of the states reached, averaged over the rollouts.",
        "",
        "| policy | stepping | success | mean summed cost | wall clock (both policies) |",
        "|---|---|---|---|---|",
    ]
    for stepping, r in res.items():
        lines += [
            f"| `MazeWaypointController` (gain {ctrl['gain']:g}) | {stepping} | {r['expert_success']}/{n} | "
            f"{r['expert_cost']:.2f} | {r['wall_s']:.1f} s |",
            f"| uniform random actions | {stepping} | {r['random_success']}/{n} | {r['random_cost']:.2f} | |",
        ]
    lines += [
        "",
        f"From {spec['source']}: the authors' waypoint controller {spec['expert_success']}/{n} with cost "
        f"{spec['expert_cost']:.2f}, random actions {spec['random_success']}/{n} with cost {spec['random_cost']:.1f}.",
        "",
    ]
    text = "\n".join(lines)
    if analysis:
        text += "\n" + analysis.strip("\n") + "\n"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stepping", default="faithful", choices=["faithful", "coarse"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-rollouts", type=int, default=16)
    parser.add_argument("--write", action="store_true", help="both steppings; write the results file and page")
    parser.add_argument("--render", action="store_true", help="only rewrite the page from the results file")
    args = parser.parse_args()
    if args.render:
        write_page(json.loads(RESULTS_JSON.read_text()))
        return
    n = args.num_rollouts
    steppings = ["faithful", "coarse"] if args.write else [args.stepping]
    results = {}
    for stepping in steppings:
        r = results[stepping] = measure(stepping, n, args.seed)
        print(f"stepping={stepping} seed={args.seed} wall_s={r['wall_s']:.1f}")
        print(f"expert_success={r['expert_success']}/{n} random_success={r['random_success']}/{n} "
              f"expert_cost={r['expert_cost']:.2f} random_cost={r['random_cost']:.2f}")
    if args.write:
        from moprl.envs.maze import MazeWaypointController

        ctrl = MazeWaypointController()
        record = {"rollouts": n, "seed": args.seed, "results": results, "spec": SPEC,
                  "controller": {"gain": ctrl.gain, "f_max": ctrl.f_max, "tol": ctrl.tol},
                  "provenance": rio.provenance()}
        text = json.dumps(record, indent=2) + "\n"
        RESULTS_JSON.write_text(text)
        write_page(json.loads(text))


def write_page(record: dict) -> None:
    RESULTS_MD.write_text(render(record, ANALYSIS_MD.read_text() if ANALYSIS_MD.exists() else None))


if __name__ == "__main__":
    main()
