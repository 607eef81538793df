"""Reference figures of the Maze domain: a waypoint controller against random actions.

Runs 16 rollouts of each on the true MuJoCo env and prints their success counts
and mean summed ground-truth cost (the cost of the 30 states reached).

Usage:
    python benchmarks/maze_reference.py [--stepping faithful|coarse] [--seed 0]

Expected (paper's spec): about 15/16 and 0/16, with summed costs near 5.45 and 15.2.
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs.utils import RandomPolicy

from moprl import keys
from moprl.envs import MazeEnv, maze_cost
from moprl.envs.maze import MazeWaypointController


def run(policy_name: str, n: int, seed: int, stepping: str) -> tuple[int, float]:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stepping", default="faithful", choices=["faithful", "coarse"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-rollouts", type=int, default=16)
    args = parser.parse_args()
    t0 = time.perf_counter()
    es, ec = run("expert", args.num_rollouts, args.seed, args.stepping)
    rs, rc = run("random", args.num_rollouts, args.seed, args.stepping)
    n = args.num_rollouts
    print(f"stepping={args.stepping} seed={args.seed} wall_s={time.perf_counter() - t0:.1f}")
    print(f"expert_success={es}/{n} random_success={rs}/{n} expert_cost={ec:.2f} random_cost={rc:.2f}")


if __name__ == "__main__":
    main()
