"""A saved MoP-RL run's reward ensemble as the reward of a fresh maze env, through LearnedRewardTransform.

No recipe, no hydra: the run folder's config.yaml says how the ensemble was built, its latest checkpoint
holds the weights (moprl.transforms.load_run_reward, torch.load(weights_only=True)), and the transform puts
the learned reward in ("next", "reward") of any TorchRL env, the env's own reward kept beside it.

    python -m moprl_recipes.mop_rl domain=maze_lowdim                 # makes a run folder (or use one you have)
    python docs/examples/load_reward_transform.py runs/mop_rl/maze_lowdim/latest
"""

import argparse
from pathlib import Path

import torch
import yaml
from torch import nn
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from moprl import keys
from moprl.envs import MazeEnv
from moprl.models import RewardEnsemble
from moprl.transforms import LearnedRewardTransform, load_run_reward

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("run_dir", type=Path, help="a MoP-RL run folder (it holds config.yaml and checkpoints/)")
p.add_argument("--episodes", type=int, default=20, help="random-action episodes to score")
p.add_argument("--seed", type=int, default=0)
args = p.parse_args()
torch.manual_seed(args.seed)

# 1. the ensemble the run trained: built as its config says, filled from its newest checkpoint
cfg = yaml.safe_load((args.run_dir / "config.yaml").read_text())
r, domain = cfg["reward"], cfg["domain"]
activations = {"selu": nn.SELU, "silu": nn.SiLU, "swish": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh,
               "leaky_relu": nn.LeakyReLU, "elu": nn.ELU}
reward = load_run_reward(args.run_dir, RewardEnsemble(
    domain["obs_dim"], domain["action_dim"] if r["use_action"] else None, num_members=r["num_members"],
    num_cells=r["num_cells"], depth=r["depth"], activation=activations[r["activation"]]))

# 2. a fresh env whose reward is the learned one; the maze's own reward is kept for comparison
maze = domain["env"]
env = TransformedEnv(MazeEnv(seed=args.seed, horizon=maze["horizon"], f_max=maze["f_max"], stepping=maze["stepping"]),
                     LearnedRewardTransform(reward, true_reward_key=keys.NEXT_TRUE_REWARD))
check_env_specs(env, seed=args.seed)

# 3. score random-action episodes with both rewards
data = env.rollout(args.episodes * maze["horizon"], break_when_any_done=False)  # resets after each episode
learned, true = data[keys.NEXT_REWARD].flatten(), data[keys.NEXT_TRUE_REWARD].flatten()
corr = float(torch.corrcoef(torch.stack([learned, true]))[0, 1])
print(f"reward: {reward.num_members} members from {args.run_dir}; steps={learned.numel()} "
      f"learned_mean={learned.mean():.3f} true_mean={true.mean():.3f} correlation={corr:.3f}")
