"""Env steps per second of MazeEnv: faithful, coarse and pixel modes, single and batched.

Usage:
    python benchmarks/env_speed.py [--steps 300]

Batched means a TorchRL ``SerialEnv`` of 8 and a ``ParallelEnv`` of 2 workers
(this machine has 2 cores). Random actions; the figures are env steps per
second summed over the batch.
"""

from __future__ import annotations

import argparse
import functools
import time

import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import RandomPolicy

from moprl.envs import MazeEnv


def sps(env, steps: int) -> float:
    policy = RandomPolicy(env.action_spec)
    env.rollout(5, policy, break_when_any_done=False)  # warm-up (renderer, workers)
    n_batch = max(1, env.batch_size.numel())
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        td = env.rollout(30, policy, break_when_any_done=False)
        done += td.shape[-1] * n_batch
    return done / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    torch.manual_seed(0)
    modes = {
        "faithful": dict(stepping="faithful"),
        "coarse": dict(stepping="coarse"),
        "pixels": dict(stepping="faithful", from_pixels=True),
        "pixels_coarse": dict(stepping="coarse", from_pixels=True),
    }
    rows = []
    for name, kw in modes.items():
        make = functools.partial(MazeEnv, **kw)
        single = sps(make(seed=0), args.steps)
        serial = sps(SerialEnv(8, make), args.steps * 2)
        par = ParallelEnv(2, make)
        parallel = sps(par, args.steps * 2)
        par.close()
        rows.append((name, single, serial, parallel))
    print(f"{'mode':<14}{'single':>10}{'serial x8':>12}{'parallel x2':>13}   (env steps/s)")
    for name, a, b, c in rows:
        print(f"{name:<14}{a:>10.0f}{b:>12.0f}{c:>13.0f}")
    print(" ".join(f"{n}_sps={a:.0f}" for n, a, _, _ in rows))


if __name__ == "__main__":
    main()
