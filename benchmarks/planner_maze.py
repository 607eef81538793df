"""Acceptance of the CEM planner on Maze-LowDim: learned dynamics, ground-truth reward.

Collects random trajectories in the real maze, trains a DynamicsModel on them,
then plans with moprl's CEMPlanner over a LearnedModelEnv whose reward is the
hidden ground truth (``OracleReward(maze_reward)``: the negated maze cost of
each predicted state). 16 episodes run at once, as one batch of 16 start
states (a ``SerialEnv`` of 16 MazeEnvs), and the success rule is applied to
the final real states. Target: success >= 14/16.

Usage:
    python benchmarks/planner_maze.py [--trajectories 1000] [--epochs 100] [--horizon 15]
    python benchmarks/planner_maze.py --preset icem --seed 1   # a recipe preset's planner

The planning horizon is fixed (it does not shrink near the episode's end). ``--preset NAME``
plans with ``moprl_recipes/conf/planner/NAME.yaml`` exactly as the recipe builds it
(``moprl_recipes.factories.make_planner``: its horizon, population, elites and iCEM options;
the CEM flags are then ignored).
The last line is ``success=K/16``.
"""

from __future__ import annotations

import argparse
import functools
import time

import torch
from torch import nn
from torchrl.envs import SerialEnv

from moprl import keys
from moprl.envs.ground_truth import maze_cost, maze_reward, maze_success
from moprl.envs.maze import MazeEnv
from moprl.envs.model_env import LearnedModelEnv
from moprl.models.oracle import OracleReward
from moprl.planning import CEMPlanner


def train_dynamics(args) -> tuple[nn.Module, int, float]:
    """Random data in the real maze, then a fitted DynamicsModel (the paper's recipe)."""
    from moprl.models import DynamicsModel, DynamicsTrainer
    from moprl.pretrain.exploration import collect_random

    t0 = time.perf_counter()
    env = MazeEnv(seed=args.seed, stepping=args.stepping)
    buffer, env_steps = collect_random(env, num_trajectories=args.trajectories, seed=args.seed)
    dyn = DynamicsModel(2, 2, num_cells=512, depth=3, activation=nn.SiLU)
    trainer = DynamicsTrainer(
        dyn,
        lr=args.lr,
        weight_decay=args.weight_decay,
        epochs=args.epochs,
        batch_size=args.batch_size,
        generator=torch.Generator().manual_seed(args.seed),
    )
    metrics = trainer.train(buffer)
    print(f"dynamics training metrics: {metrics}")
    return dyn.eval(), env_steps, time.perf_counter() - t0


def evaluate(planner: CEMPlanner, n: int, seed: int, stepping: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Runs ``n`` real episodes as one batch; returns (final states [n, 2], summed true cost [n])."""
    make = functools.partial(MazeEnv, stepping=stepping)
    horizon = MazeEnv(stepping=stepping).horizon
    env = SerialEnv(n, make, create_env_kwargs=[{"seed": seed + i} for i in range(n)])
    env.set_seed(seed)
    planner.reset_warm_start()
    with torch.no_grad():
        td = env.rollout(horizon, planner, break_when_any_done=False)
    env.close()
    states = td.get(keys.NEXT_OBS)  # [n, T, 2]
    return states[:, -1], maze_cost(states).sum(-1)


def preset_planner(name: str, model_env, episode_length: int, gen: torch.Generator) -> CEMPlanner:
    """The planner the recipe builds from ``conf/planner/<name>.yaml``."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from moprl_recipes.factories import make_planner

    path = Path(__file__).resolve().parents[1] / "moprl_recipes" / "conf" / "planner" / f"{name}.yaml"
    if not path.exists():
        raise SystemExit(f"--preset {name!r}: no {path}")
    cfg = OmegaConf.create({"planner": OmegaConf.load(path), "domain": {"episode_length": episode_length}})
    return make_planner(cfg, model_env, gen)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=1000)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--weight-decay", type=float, default=1e-4)
    parser.add_argument(
        "--batch-size", type=int, default=256, help="authors: 32; 256 converges in far less wall time on CPU"
    )
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--population", type=int, default=200)
    parser.add_argument("--elites", type=int, default=20)
    parser.add_argument("--warm-start", action="store_true")
    parser.add_argument("--preset", default=None, help="plan with moprl_recipes/conf/planner/PRESET.yaml instead")
    parser.add_argument("--starts", type=int, default=16)
    parser.add_argument("--stepping", default="faithful", choices=["faithful", "coarse"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--save-dynamics", default=None, help="save the trained DynamicsModel here")
    parser.add_argument("--load-dynamics", default=None, help="skip data and training; load this model")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    # --- seeding, once ---------------------------------------------------------
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)

    if args.load_dynamics:
        from moprl.models import DynamicsModel

        dyn, env_steps, t_train = DynamicsModel.load(args.load_dynamics).eval(), 0, 0.0
        print(f"dynamics loaded from {args.load_dynamics}")
    else:
        dyn, env_steps, t_train = train_dynamics(args)
        if args.save_dynamics:
            dyn.save(args.save_dynamics)
        print(
            f"dynamics: {args.trajectories} random trajectories ({env_steps} env steps), "
            f"{args.epochs} epochs, {t_train:.0f} s"
        )
    real = MazeEnv(stepping=args.stepping)
    model_env = LearnedModelEnv(dyn, OracleReward(maze_reward), real.action_spec, obs_dim=2)
    if args.preset:
        planner = preset_planner(args.preset, model_env, real.horizon, gen)
    else:
        planner = CEMPlanner(
            model_env,
            args.horizon,
            args.iterations,
            args.population,
            args.elites,
            warm_start=args.warm_start,
            generator=gen,
        )
    t0 = time.perf_counter()
    final, cost = evaluate(planner, args.starts, 10_000 + args.seed, args.stepping)
    ok = maze_success(final)
    print(
        f"planning: horizon={planner.planning_horizon} iterations={planner.optim_steps} "
        f"population={planner.num_candidates} elites={planner.top_k} warm_start={planner.warm_start} "
        f"preset={args.preset}; {time.perf_counter() - t0:.0f} s for "
        f"{args.starts} episodes"
    )
    print(f"mean summed true cost {cost.mean():.2f}")
    print(
        f"final distance to goal: {[round(float(d), 3) for d in ((final - torch.tensor([0.25, -0.25])) ** 2).mean(-1).sqrt()]}"
    )
    print(f"success={int(ok.sum())}/{args.starts}")


if __name__ == "__main__":
    main()
