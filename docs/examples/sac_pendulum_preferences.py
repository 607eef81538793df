"""Stock TorchRL SAC on gymnasium's Pendulum-v1, learning from preferences through LearnedRewardTransform.

No recipe, no hydra: torchrl's SACLoss, Collector and replay buffer as in any SAC script, plus moprl's
preference loop (docs/preference_loop.md). SAC never sees the env's reward: every batch it samples is
relabelled by the learned reward (LearnedRewardTransform on the buffer). A synthetic labeler stands in
for a person and judges pairs of 50-step segments by Pendulum's true reward. ``--reward true`` runs the
same SAC on the true reward (the reference the benchmark compares with).

    python docs/examples/sac_pendulum_preferences.py                      # 20k env steps, 200 queries
    python docs/examples/sac_pendulum_preferences.py --reward true        # the same SAC on the true reward
    python docs/examples/sac_pendulum_preferences.py --frames 400 --queries 20 --init-frames 200 \
        --query-every 100 --eval-episodes 1                               # seconds: the test suite's budget
"""

import argparse
import json
import tempfile
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from moprl import keys
from moprl.models import RewardEnsemble
from moprl.preferences import PreferenceDataset, QuerySelector, RewardTrainer, SyntheticLabeler
from moprl.transforms import LearnedRewardTransform

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("--reward", choices=["preferences", "true"], default="preferences")
p.add_argument("--frames", type=int, default=10_000, help="env steps in all (random ones included)")
p.add_argument("--queries", type=int, default=200, help="preference labels in all")
p.add_argument("--seed", type=int, default=0)
p.add_argument("--init-frames", type=int, default=1000, help="random-action steps before SAC acts")
p.add_argument("--query-every", type=int, default=1000, help="env steps between two rounds of queries")
p.add_argument("--queries-per-round", type=int, default=20)
p.add_argument("--segment", type=int, default=50, help="steps per queried segment")
p.add_argument("--eval-episodes", type=int, default=10)
p.add_argument("--eval-seed", type=int, default=10_000, help="the first evaluation episode's env seed")
p.add_argument("--run-dir", default=None, help="where the preference dataset is written (default: a temp dir)")
p.add_argument("--json", default=None, help="write the results here")
p.add_argument("--threads", type=int, default=1)
args = p.parse_args()
torch.set_num_threads(args.threads)
torch.manual_seed(args.seed)
start = time.time()

# ---------------------------------------------------------------- a stock TorchRL SAC set-up
env = GymEnv("Pendulum-v1")
env.set_seed(args.seed)
obs_dim, action_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
actor = ProbabilisticActor(
    TensorDictModule(nn.Sequential(MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=[128, 128],
                                       activation_class=nn.ReLU), NormalParamExtractor()),
                     in_keys=["observation"], out_keys=["loc", "scale"]),
    in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
    distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high})
qvalue = ValueOperator(MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=[128, 128],
                           activation_class=nn.ReLU), in_keys=["observation", "action"])
loss = SACLoss(actor, qvalue, num_qvalue_nets=2)
loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
target_update = SoftUpdate(loss, eps=0.995)
optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
collector = Collector(env, actor, frames_per_batch=100, total_frames=args.frames,
                      init_random_frames=args.init_frames, auto_register_policy_transforms=False)
rb = TensorDictReplayBuffer(storage=LazyTensorStorage(args.frames), batch_size=256)


def pendulum_reward(obs, action):
    """Pendulum-v1's reward of a step from the observation before it: -(θ² + 0.1 θ̇² + 0.001 u²)."""
    theta = torch.atan2(obs[..., 1], obs[..., 0])
    return -(theta**2 + 0.1 * obs[..., 2] ** 2 + 0.001 * action[..., 0] ** 2)


# ------------------------------------------------------------ the preference loop (added lines)
H, M = args.segment, 4 * args.queries_per_round  # segment length, segments drawn per round
if args.reward == "preferences":
    # --8<-- [start:setup]
    g = torch.Generator().manual_seed(args.seed)
    reward = RewardEnsemble(obs_dim, action_dim, num_members=3, num_cells=64, depth=2)
    trainer = RewardTrainer(reward, lr=1e-3, batch_size=32, epochs=30, generator=g)
    selector = QuerySelector(reward, strategy="info_gain", pool_size=10 * args.queries_per_round,
                             num_queries=args.queries_per_round, generator=g)
    labeler = SyntheticLabeler(pendulum_reward)  # stands in for a person: any moprl Labeler
    dataset = PreferenceDataset(args.run_dir or tempfile.mkdtemp(), horizon=H)
    # segments of H consecutive steps of one episode, drawn from SAC's own buffer
    segments = TensorDictReplayBuffer(storage=rb.storage, batch_size=M * H, generator=g, sampler=SliceSampler(
        slice_len=H, traj_key=keys.TRAJ_IDS, strict_length=True))
    # SAC reads ("next", "reward"): every batch it samples gets the current learned reward
    rb.append_transform(LearnedRewardTransform(reward, obs_key=keys.OBS, true_reward_key=keys.NEXT_TRUE_REWARD))
    # --8<-- [end:setup]


# --8<-- [start:round]
def ask_and_learn(num_queries):
    """One round: draw segments, ask the most informative pairs, store the labels, refit the reward."""
    seg = segments.sample().reshape(M, H)  # only what a person sees goes into a query: states, actions
    candidates = TensorDict({keys.OBS: seg[keys.OBS], keys.ACTION: seg[keys.ACTION],
                             keys.START_ID: torch.zeros(M, dtype=torch.long)}, [M])  # any two may pair
    selector.num_queries = num_queries
    pairs = labeler.label(selector.select(candidates))
    dataset.append(pairs, source=labeler.source, labeler_id=labeler.labeler_id)
    if len(dataset) == len(pairs):  # first round: z-score the reward's inputs on the data so far
        stored = rb.storage[: len(rb)]
        reward.fit_input_normalizer(stored[keys.OBS], stored[keys.ACTION])
    return trainer.train(dataset.as_tensordict(answered_only=True))
# --8<-- [end:round]


# ------------------------------------------------------------------- the SAC loop
asked, metrics, next_round = 0, {}, args.init_frames
for data in collector:
    rb.extend(data.reshape(-1))
    if len(rb) % 1000 < data.numel():  # progress: the env's own reward, which SAC never reads
        print(f"env_steps={len(rb)} queries={asked} true_reward_per_step={data['next', 'reward'].mean():.3f}",
              flush=True)
    # --8<-- [start:call]
    if args.reward == "preferences" and len(rb) >= next_round and asked < args.queries and len(rb) > H:
        n = min(args.queries_per_round, args.queries - asked)
        metrics = ask_and_learn(n)
        asked, next_round = asked + n, next_round + args.query_every
    # --8<-- [end:call]
    if len(rb) < args.init_frames:
        continue
    for _ in range(data.numel()):  # one update per env step
        batch = rb.sample()
        out = loss(batch)
        optim.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        optim.step()
        target_update.step()
collector.shutdown()

# --------------------------------------------------------------- evaluation on the true reward
eval_env = GymEnv("Pendulum-v1")
returns = []
with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
    for k in range(args.eval_episodes):
        eval_env.set_seed(args.eval_seed + k)
        returns.append(float(eval_env.rollout(200, actor)["next", "reward"].sum()))
result = {
    "reward": args.reward, "seed": args.seed, "eval/return": sum(returns) / len(returns), "eval/returns": returns,
    "env_steps": len(rb), "num_queries": asked, "num_labels": len(dataset) if args.reward == "preferences" else 0,
    "reward/train_accuracy": metrics.get("train/accuracy"), "eval_seed": args.eval_seed,
    "time_s": round(time.time() - start, 1),
}
print(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in result.items()
               if k != "eval/returns"), flush=True)
if args.json:
    with open(args.json, "w") as f:
        json.dump(result, f, indent=2)
