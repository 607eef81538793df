"""Measure the learned models' quality on Maze-LowDim.

1. Collects ``--num-trajectories`` (1000) random trajectories with
   :func:`moprl.pretrain.exploration.collect_random`, plus ``--num-test``
   (200) more with another seed, held out for the open-loop error and the
   held-out preference pairs.
2. Trains a :class:`~moprl.models.DynamicsModel` (3×512 swish, the authors')
   with :class:`~moprl.models.DynamicsTrainer` (lr 1e-3, weight decay 1e-4,
   up to 100 epochs, 90/10 split, patience 5). The authors' batch is 32; on
   this 2-core CPU we use ``--dyn-batch`` 256 (about 8× fewer optimiser
   steps per epoch), documented in the printed config.
3. Trains a :class:`~moprl.models.RewardEnsemble` (3 × 3×512 SELU, state
   only) with :class:`~moprl.preferences.trainer.RewardTrainer` (lr 2e-4,
   batch 10, 50 epochs, L2 output penalty 0.01) on ``--num-pairs`` (200)
   pairs of random training trajectories, each an observation sequence
   ``[2, 30, 2]`` (the states reached, ``("next", "observation")``), labelled
   by the higher summed ground-truth ``maze_reward``. Accuracy is measured
   on ``--num-eval-pairs`` (500) pairs of the held-out trajectories.

The last line printed is::

    dyn_one_step_rmse=X dyn_open_loop_rmse_30=Y zero_delta_rmse=Z reward_pair_accuracy=A

``dyn_one_step_rmse`` and ``zero_delta_rmse`` (predicting no change) are on the
dynamics validation split, in original units (metres); the open-loop error is
over 30 steps from the start of each held-out trajectory.

Measured 2026-12-13 (``python benchmarks/model_quality.py --threads 1``, seed 0,
faithful stepping, 2-core machine shared with other jobs): collection of
30000 + 6000 env steps 254 s; dynamics early-stopped after 55 epochs (best
49) in 364 s, val one-step RMSE 0.00520 against 0.06040 for predicting no
change, open-loop-30 RMSE 0.02575 against 0.15481 for no change; reward
ensemble train accuracy 0.95, held-out accuracy 0.938 on 500 pairs, 418 s::

    dyn_one_step_rmse=0.00520 dyn_open_loop_rmse_30=0.02575 zero_delta_rmse=0.06040 reward_pair_accuracy=0.9380
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict

from moprl import keys
from moprl.envs import MazeEnv
from moprl.envs.ground_truth import maze_reward
from moprl.models import DynamicsModel, DynamicsTrainer, RewardEnsemble
from moprl.preferences.trainer import RewardTrainer
from moprl.pretrain.exploration import collect_random

HORIZON = 30


def trajectories(buffer, n: int) -> TensorDict:
    data = buffer[:].to_tensordict().reshape(n, HORIZON)
    ids = data[keys.TRAJ_IDS]
    if not (ids == ids[:, :1]).all():
        raise RuntimeError("the buffer does not hold whole 30-step trajectories in order")
    return data


def random_pairs(traj: TensorDict, num_pairs: int, g: torch.Generator) -> TensorDict:
    n = traj.batch_size[0]
    first = torch.randint(n, (num_pairs,), generator=g)
    second = (first + torch.randint(1, n, (num_pairs,), generator=g)) % n  # never the same trajectory
    states = traj[keys.NEXT_OBS]  # [N, 30, 2]: OBS[t] is the state reached after ACTION[t]
    obs = torch.stack([states[first], states[second]], 1)  # [P, 2, 30, 2]
    ret = maze_reward(obs).sum(-1)  # [P, 2] ground truth, labeler side only
    label = torch.where(ret[:, 0] > ret[:, 1], 1.0, torch.where(ret[:, 0] < ret[:, 1], 0.0, 0.5))
    return TensorDict(
        {keys.OBS: obs, keys.PREF_LABEL: label, keys.PREF_MASK: torch.ones(num_pairs, dtype=torch.bool)},
        batch_size=[num_pairs],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description="Maze-LowDim model quality")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-trajectories", type=int, default=1000)
    parser.add_argument("--num-test", type=int, default=200)
    parser.add_argument("--stepping", choices=["faithful", "coarse"], default="faithful")
    parser.add_argument("--dyn-batch", type=int, default=256)
    parser.add_argument("--dyn-epochs", type=int, default=100)
    parser.add_argument("--num-pairs", type=int, default=200)
    parser.add_argument("--num-eval-pairs", type=int, default=500)
    parser.add_argument("--reward-epochs", type=int, default=50)
    parser.add_argument("--l2-penalty", type=float, default=0.01)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    print(f"config: {vars(args)}")

    # --- seeding: the only place global state is touched ---------------------
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    g = torch.Generator().manual_seed(args.seed)
    # ---------------------------------------------------------------------------

    t0 = time.perf_counter()
    buf, steps = collect_random(
        MazeEnv(seed=args.seed, stepping=args.stepping), args.num_trajectories, seed=args.seed
    )
    test_buf, test_steps = collect_random(
        MazeEnv(seed=args.seed + 10_000, stepping=args.stepping), args.num_test, seed=args.seed + 10_000
    )
    train_traj = trajectories(buf, args.num_trajectories)
    test_traj = trajectories(test_buf, args.num_test)
    print(f"collected {steps} + {test_steps} env steps in {time.perf_counter() - t0:.1f}s")

    t0 = time.perf_counter()
    dyn = DynamicsModel(obs_dim=2, action_dim=2)
    trainer = DynamicsTrainer(
        dyn,
        lr=1e-3,
        weight_decay=1e-4,
        epochs=args.dyn_epochs,
        batch_size=args.dyn_batch,
        generator=g,
        progress=lambda e, m: (
            print(f"  dyn epoch {e:3d} train {m['train/loss']:.5f} val {m['val/loss']:.5f}", flush=True)
            if e % 10 == 0
            else None
        ),
    )
    dm = trainer.train(buf)
    open_loop = trainer.open_loop_rmse(test_traj, HORIZON)
    zero_open_loop = float((test_traj[keys.OBS][:, :1] - test_traj[keys.NEXT_OBS]).pow(2).mean().sqrt())
    print(
        f"dynamics: {dm}  open-loop-30 {open_loop:.5f} (no-change open-loop {zero_open_loop:.5f}) "
        f"in {time.perf_counter() - t0:.1f}s"
    )

    t0 = time.perf_counter()
    train_pairs = random_pairs(train_traj, args.num_pairs, g)
    eval_pairs = random_pairs(test_traj, args.num_eval_pairs, g)
    reward = RewardEnsemble(obs_dim=2)
    rtrainer = RewardTrainer(
        reward, lr=2e-4, batch_size=10, epochs=args.reward_epochs, l2_penalty=args.l2_penalty, generator=g
    )
    rm = rtrainer.train(train_pairs)
    em = rtrainer.evaluate(eval_pairs)
    print(f"reward: {rm} {em} in {time.perf_counter() - t0:.1f}s")

    print(
        f"dyn_one_step_rmse={dm['val/one_step_rmse']:.5f} dyn_open_loop_rmse_30={open_loop:.5f} "
        f"zero_delta_rmse={dm['val/zero_delta_rmse']:.5f} reward_pair_accuracy={em['eval/accuracy']:.4f}"
    )


if __name__ == "__main__":
    main()
