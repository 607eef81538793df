"""MoP-RL's planner and candidate collector on a TorchRL env of your choosing: the maze.

No recipe, no hydra: random data in the real env, a learned dynamics model fitted on it,
CEM planning over the learned model (here with the maze's true reward: swap in a
``moprl.models.RewardEnsemble`` to plan with a learned one), and a collector that stores the
real transitions and the planner's candidate trajectories in two TorchRL replay buffers.

    python docs/examples/planner_on_maze.py            # about a minute on 2 CPU cores
    python docs/examples/planner_on_maze.py --tiny     # seconds: the test suite's budget
"""

import argparse

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from moprl import keys
from moprl.collectors import PlanningCollector
from moprl.envs import MazeEnv, maze_reward, maze_success
from moprl.envs.model_env import LearnedModelEnv
from moprl.models import DynamicsModel, DynamicsTrainer
from moprl.models.oracle import OracleReward
from moprl.planning import CEMPlanner
from moprl.pretrain import collect_random

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("--tiny", action="store_true", help="a tiny budget (the test suite's)")
p.add_argument("--seed", type=int, default=0)
args = p.parse_args()
T = 6 if args.tiny else 30  # steps per episode
trajectories, epochs, episodes = (8, 2, 2) if args.tiny else (300, 30, 8)
horizon, iterations, population, elites, m_keep = (4, 2, 16, 4, 2) if args.tiny else (15, 5, 200, 20, 10)
torch.manual_seed(args.seed)


def make_env(seed):  # any TorchRL env with an observation and a bounded action works here
    return MazeEnv(seed=seed, stepping="coarse", horizon=T)


# 1. random data in the real env, and a dynamics model fitted on it
random_data, _ = collect_random(make_env(args.seed + 1000), trajectories, max_steps=T, seed=args.seed)
dynamics = DynamicsModel(obs_dim=2, action_dim=2, num_cells=128, depth=2)
DynamicsTrainer(dynamics, epochs=epochs, batch_size=256, generator=torch.Generator().manual_seed(args.seed)).train(random_data)
dynamics.eval()

# 2. CEM over a TorchRL env that steps the learned model; the reward is the true one here
env = make_env(args.seed)
model_env = LearnedModelEnv(dynamics, OracleReward(maze_reward), action_spec=env.action_spec_unbatched)
planner = CEMPlanner(model_env, horizon, iterations, population, elites,
                     generator=torch.Generator().manual_seed(args.seed))

# 3. collect: one episode per batch; the transitions and the candidates go to TorchRL buffers
transitions = TensorDictReplayBuffer(storage=LazyTensorStorage(episodes * T))
candidates = TensorDictReplayBuffer(storage=LazyTensorStorage(episodes * iterations * m_keep))
collector = PlanningCollector(env, planner, frames_per_batch=T, total_frames=episodes * T, candidates=candidates,
                              transitions=transitions, m_keep=m_keep, episode_length=T,
                              generator=torch.Generator().manual_seed(args.seed))
successes = [bool(maze_success(batch[keys.NEXT_OBS][-1])) for batch in collector]
collector.shutdown()

item = candidates[0]  # one imagined trajectory: H states, actions, predicted rewards, CEM iteration, ...
print(f"imagined trajectory: observation {tuple(item[keys.OBS].shape)}, cem_iter {int(item[keys.CEM_ITER])}, "
      f"elite {bool(item[keys.IS_ELITE])}, episode {int(item[keys.EPISODE_ID])}, step {int(item[keys.STEP_ID])}")
print(f"success_rate={sum(successes) / len(successes):.3f} episodes={len(successes)} "
      f"transitions={len(transitions)} candidates={len(candidates)} env_steps={collector.env_steps}")
