"""Random exploration's cost per maze step: TorchRL's RandomPolicy on the composite spec against the leaf spec.

``moprl.pretrain.exploration.collect_random`` gives :class:`torchrl.envs.utils.RandomPolicy` the
env's leaf action spec (same draws in the same order as the composite ``full_action_spec``, without
the tensordict the composite builds every step). This script measures both side by side, in one
process, on the same env, alternating them ``--repeats`` times: a TorchRL ``Collector`` of one
trajectory per batch, as ``collect_random`` runs it. It also times the maze's per-step true reward,
the float64 tensor cost (``maze_path_cost``) against its python-float twin (``maze_path_cost_xy``),
on the same positions. CPU time (``time.process_time``) is the headline, since the wall clock of a
shared machine moves with the other jobs; the wall clock is printed beside it.

Usage:
    python benchmarks/exploration_speed.py [--trajectories 40] [--repeats 3] [--threads 1]

Final line: ``composite_ms=… leaf_ms=… speedup=… reward_tensor_us=… reward_xy_us=… reward_speedup=…``
(CPU milliseconds per env step, microseconds per reward call).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy

from moprl import keys
from moprl.envs import MazeEnv
from moprl.envs.ground_truth import MAZE_GATES, MAZE_GOAL, maze_path_cost, maze_path_cost_xy
from moprl.pretrain.exploration import _random_policy


def collect_ms(env: MazeEnv, policy: RandomPolicy, trajectories: int) -> tuple[float, float, torch.Tensor]:
    """CPU and wall milliseconds per env step of ``trajectories`` collected trajectories, and their actions."""
    torch.manual_seed(0)
    env.set_seed(0)
    collector = Collector(env, policy, frames_per_batch=env.horizon, total_frames=env.horizon * trajectories,
                          auto_register_policy_transforms=False)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    actions = torch.cat([batch[keys.ACTION] for batch in collector])
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    collector.shutdown(close_env=False)
    steps = actions.shape[0]
    return 1e3 * cpu / steps, 1e3 * wall / steps, actions


def reward_us(positions: torch.Tensor) -> tuple[float, float]:
    """CPU microseconds per call of the tensor cost and of the python-float cost, on the same positions."""
    cpu0 = time.process_time()
    for p in positions:
        float(-maze_path_cost(p, MAZE_GATES, MAZE_GOAL))
    tensor = time.process_time() - cpu0
    pairs = positions.tolist()
    cpu0 = time.process_time()
    for x, y in pairs:
        -maze_path_cost_xy(x, y, MAZE_GATES, MAZE_GOAL)
    xy = time.process_time() - cpu0
    return 1e6 * tensor / len(pairs), 1e6 * xy / len(pairs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trajectories", type=int, default=40)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    env = MazeEnv(seed=0, stepping="coarse")
    policies = {"composite": RandomPolicy(env.full_action_spec), "leaf": _random_policy(env)}
    collect_ms(env, policies["leaf"], 2)  # warm-up
    cpu: dict[str, list[float]] = {k: [] for k in policies}
    wall: dict[str, list[float]] = {k: [] for k in policies}
    actions = {}
    for _ in range(args.repeats):
        for name, policy in policies.items():
            c, w, actions[name] = collect_ms(env, policy, args.trajectories)
            cpu[name].append(c)
            wall[name].append(w)
    same = torch.equal(actions["composite"], actions["leaf"])
    for name in policies:
        print(f"{name:9s} policy: {statistics.median(cpu[name]):.3f} ms CPU per step "
              f"({statistics.median(wall[name]):.3f} ms wall), runs {[round(v, 3) for v in cpu[name]]}")
    print(f"same actions: {same}")
    g = torch.Generator().manual_seed(0)
    positions = (torch.rand(5000, 2, generator=g, dtype=torch.float64) - 0.5) * 0.6
    r_tensor, r_xy = reward_us(positions)
    print(f"reward per step: tensor {r_tensor:.1f} us, python floats {r_xy:.1f} us")
    c_ms, l_ms = statistics.median(cpu["composite"]), statistics.median(cpu["leaf"])
    print(f"composite_ms={c_ms:.3f} leaf_ms={l_ms:.3f} speedup={c_ms / l_ms:.2f} "
          f"reward_tensor_us={r_tensor:.1f} reward_xy_us={r_xy:.1f} reward_speedup={r_tensor / r_xy:.1f}")
    if not same:
        raise SystemExit("the two policies drew different actions")


if __name__ == "__main__":
    main()
