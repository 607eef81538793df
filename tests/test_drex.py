"""Tests of moprl.pretrain.drex: ε-greedy noise, model rollouts, ranking, pre-training."""

from __future__ import annotations

import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded

from moprl import keys
from moprl.envs import MazeEnv
from moprl.envs.model_env import LearnedModelEnv
from moprl.models import DynamicsModel, DynamicsTrainer, RewardEnsemble
from moprl.preferences.dataset import PreferenceDataset
from moprl.preferences.trainer import RewardTrainer
from moprl.pretrain.bc import BCEnsemble, train_bc
from moprl.pretrain.demos import ScriptedMazeDemonstrator, collect_demos
from moprl.pretrain.drex import (
    DEMO_NOISE,
    DREX_NOISE,
    EpsilonGreedy,
    drex_rollouts,
    ground_truth_pair_accuracy,
    pretrain_reward_drex,
    rank_drex_pairs,
)
from moprl.testing import make_toy_model_env

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


class ConstantPolicy(torch.nn.Module):
    """Always the same action."""

    def __init__(self, action):
        super().__init__()
        self.register_buffer("a", torch.as_tensor(action, dtype=torch.float32))

    def forward(self, td):
        td.set(keys.ACTION, self.a.expand(*td.batch_size, self.a.shape[-1]).clone())
        return td


class GoalPolicy(torch.nn.Module):
    """The toy env's expert: a = clip(4 (goal - s), ±1)."""

    def forward(self, td):
        td.set(keys.ACTION, (4.0 * (torch.tensor([1.0, 0.0]) - td.get(keys.OBS))).clamp(-1.0, 1.0))
        return td


# ------------------------------------------------------------------ ε-greedy
def test_epsilon_greedy_rates_and_bounds():
    spec = Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 4.0]), shape=(2,))
    policy = ConstantPolicy([0.5, 0.5])
    g = torch.Generator().manual_seed(0)
    td = TensorDict({}, [4000])
    assert torch.equal(EpsilonGreedy(policy, spec, 0.0, g)(td.clone())[keys.ACTION], policy(td.clone())[keys.ACTION])
    uniform = EpsilonGreedy(policy, spec, 1.0, g)(td.clone())[keys.ACTION]
    assert bool(spec.is_in(uniform))
    assert torch.allclose(uniform.mean(0), torch.tensor([0.0, 2.0]), atol=0.1)
    assert float((uniform == 0.5).all(-1).float().mean()) == 0.0
    quarter = EpsilonGreedy(policy, spec, 0.25, g)(td.clone())[keys.ACTION]
    replaced = (quarter != torch.tensor([0.5, 0.5])).any(-1).float().mean()
    assert 0.22 < float(replaced) < 0.28
    # a per-sample ε: one level per element of the batch
    eps = torch.tensor([0.0, 1.0]).repeat_interleave(2000)
    mixed = EpsilonGreedy(policy, spec, eps, g)(td.clone())[keys.ACTION]
    assert bool((mixed[:2000] == 0.5).all()) and float((mixed[2000:] == 0.5).all(-1).float().mean()) == 0.0


def test_epsilon_greedy_reproducible_and_validated():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    policy = ConstantPolicy([0.0, 0.0])
    a = EpsilonGreedy(policy, spec, 0.5, torch.Generator().manual_seed(1))(TensorDict({}, [50]))[keys.ACTION]
    b = EpsilonGreedy(policy, spec, 0.5, torch.Generator().manual_seed(1))(TensorDict({}, [50]))[keys.ACTION]
    assert torch.equal(a, b)
    for bad in (-0.1, 1.5, float("nan"), torch.tensor([0.2, 2.0])):
        with pytest.raises(ValueError, match="eps"):
            EpsilonGreedy(policy, spec, bad)
    with pytest.raises(ValueError, match="bounded"):
        EpsilonGreedy(policy, Unbounded(shape=(2,)), 0.5)
    with pytest.raises(ValueError, match="broadcast"):
        EpsilonGreedy(policy, spec, torch.tensor([0.1, 0.2, 0.3]))(TensorDict({}, [4]))
    with pytest.raises(TypeError):
        EpsilonGreedy(policy, spec)  # ε has no default (the authors' undefined-ε crash)


# ------------------------------------------------------------------ rollouts
def test_rollouts_are_closed_loop_in_the_model():
    env = make_toy_model_env(dt=0.25)  # s' = s + 0.25 a, a in [-1, 1]^2
    starts = torch.tensor([[0.0, 0.0], [0.5, -0.5]])
    g = torch.Generator().manual_seed(0)
    out = drex_rollouts(env, GoalPolicy(), starts, noise_levels=(0.0, 0.5, 1.0), rollouts_per_level=3,
                        horizon=6, generator=g)
    assert out.batch_size == torch.Size([2, 3, 3, 6])
    assert torch.equal(out[DREX_NOISE][0, :, 0, 0], torch.tensor([0.0, 0.5, 1.0]))
    assert torch.equal(out[keys.START_ID][:, 0, 0, 0], torch.tensor([0, 1]))
    obs, act = out[keys.OBS], out[keys.ACTION]
    # OBS[t] is the state reached after ACTION[t]
    prev = torch.cat([starts[:, None, None, None].expand(2, 3, 3, 1, 2), obs[..., :-1, :]], -2)
    assert torch.allclose(obs, prev + 0.25 * act)
    # closed loop: with ε = 0 every action is the expert's at the state it was taken in
    assert torch.allclose(act[:, 0], (4.0 * (torch.tensor([1.0, 0.0]) - prev[:, 0])).clamp(-1, 1))
    assert bool(env.action_spec.is_in(act))
    # noise moves the trajectories away from the expert's, more with more noise
    dist = (obs - obs[:, :1]).norm(dim=-1).mean((0, 2, 3))
    assert dist[0] == 0 and dist[1] > 0 and dist[2] > dist[1]
    # the model's reward is carried along
    assert out[keys.REWARD_HAT].shape == (2, 3, 3, 6)


def test_rollouts_validate():
    env = make_toy_model_env()
    bc = BCEnsemble(2, 2)
    with pytest.raises(ValueError, match="start_obs"):
        drex_rollouts(env, bc, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="noise_levels"):
        drex_rollouts(env, bc, torch.zeros(2, 2), noise_levels=(0.5, 0.25))
    with pytest.raises(ValueError, match="noise_levels"):
        drex_rollouts(env, bc, torch.zeros(2, 2), noise_levels=(0.0, 1.5))
    with pytest.raises(ValueError, match="rollouts_per_level"):
        drex_rollouts(env, bc, torch.zeros(2, 2), rollouts_per_level=0)


# ------------------------------------------------------------------ ranking
def hand_rollouts(k=2, levels=(0.0, 0.3, 0.6), n=2, t=3):
    """Rollouts whose states encode their identity: value 100 k + 10 l + n."""
    num_levels = len(levels)
    ident = (100 * torch.arange(k)[:, None, None] + 10 * torch.arange(num_levels)[None, :, None]
             + torch.arange(n)[None, None, :]).float()
    obs = ident[..., None, None].expand(k, num_levels, n, t, 1).clone()
    noise = torch.tensor(levels)[None, :, None, None].expand(k, num_levels, n, t).clone()
    return TensorDict({keys.OBS: obs, keys.ACTION: -obs.clone(), DREX_NOISE: noise}, [k, num_levels, n, t])


def ident_of(traj_obs):
    return int(traj_obs[0, 0])


def test_ranking_on_a_hand_made_case():
    rollouts = hand_rollouts()
    demos = TensorDict({keys.OBS: torch.tensor([-1.0, -2.0])[:, None, None].expand(2, 3, 1).clone(),
                        keys.ACTION: torch.zeros(2, 3, 1)}, [2, 3])
    pairs = rank_drex_pairs(rollouts, demos, generator=torch.Generator().manual_seed(0))
    # 2 starts x 3 level pairs x 2 x 2 rollouts = 24 noise pairs; 2 demos x 12 rollouts = 24 demo pairs
    assert pairs.batch_size == torch.Size([48])
    assert pairs[keys.OBS].shape == (48, 2, 3, 1) and pairs[keys.ACTION].shape == (48, 2, 3, 1)
    assert bool(pairs[keys.PREF_MASK].all()) and pairs[keys.PREF_LABEL].dtype == torch.float32
    label = pairs[keys.PREF_LABEL]
    assert 0 < int(label.sum()) < 48  # sides are randomised
    # the (winner, loser) set, read from the states, is exactly the expected one
    got = set()
    for i in range(48):
        a, b = ident_of(pairs[keys.OBS][i, 0]), ident_of(pairs[keys.OBS][i, 1])
        got.add((a, b) if label[i] == 1 else (b, a))
    expected = set()
    for k, (i, j), n1, n2 in itertools.product(range(2), itertools.combinations(range(3), 2), range(2), range(2)):
        expected.add((100 * k + 10 * i + n1, 100 * k + 10 * j + n2))  # lower noise wins, same start
    for d, k, lvl, n in itertools.product((-1, -2), range(2), range(3), range(2)):
        expected.add((d, 100 * k + 10 * lvl + n))  # every demo beats every BC rollout
    assert got == expected and len(got) == 48
    # metadata: ε per side (demos -1) and start per side (demos -1), labels by noise order
    noise, start = pairs[DREX_NOISE], pairs[keys.START_ID]
    assert torch.equal(label, (noise[:, 0] < noise[:, 1]).float())
    is_demo = noise == DEMO_NOISE
    assert int(is_demo.any(-1).sum()) == 24 and not bool(is_demo.all(-1).any())
    noise_pairs = ~is_demo.any(-1)
    assert torch.equal(start[noise_pairs, 0], start[noise_pairs, 1])
    assert bool((start[is_demo] == -1).all())
    # actions travel with their states
    assert torch.equal(pairs[keys.ACTION][~is_demo], -pairs[keys.OBS][~is_demo])


def test_ranking_demos_in_rollout_layout_and_subsampling():
    rollouts = hand_rollouts(k=1, levels=(0.0, 0.5), n=3)
    demos = TensorDict({keys.OBS: torch.zeros(1, 3, 1), keys.ACTION: torch.zeros(1, 3, 1),
                        keys.NEXT_OBS: torch.full((1, 3, 1), -7.0)}, [1, 3])
    pairs = rank_drex_pairs(rollouts, demos, generator=torch.Generator().manual_seed(0))
    assert pairs.batch_size == torch.Size([9 + 6])
    demo_side = pairs[keys.OBS][pairs[DREX_NOISE] == DEMO_NOISE]
    assert bool((demo_side == -7.0).all())  # the states reached, not the states acted in
    sub = rank_drex_pairs(rollouts, demos, generator=torch.Generator().manual_seed(0), max_pairs=5)
    assert sub.batch_size == torch.Size([5])
    assert torch.equal(sub[keys.PREF_LABEL], (sub[DREX_NOISE][:, 0] < sub[DREX_NOISE][:, 1]).float())
    with pytest.raises(ValueError, match="demos"):
        rank_drex_pairs(rollouts, TensorDict({keys.OBS: torch.zeros(1, 4, 1), keys.ACTION: torch.zeros(1, 4, 1)}, [1, 4]))
    with pytest.raises(ValueError, match="no pairs"):
        rank_drex_pairs(hand_rollouts(levels=(0.0,)))


def test_model_pairs_are_labelled_by_noise_order():
    env = make_toy_model_env()
    g = torch.Generator().manual_seed(0)
    rollouts = drex_rollouts(env, GoalPolicy(), torch.zeros(3, 2), rollouts_per_level=4, horizon=5, generator=g)
    pairs = rank_drex_pairs(rollouts, generator=g)
    assert pairs.batch_size == torch.Size([3 * 6 * 16])
    noise = pairs[DREX_NOISE]
    assert bool((noise[:, 0] != noise[:, 1]).all())
    assert torch.equal(pairs[keys.PREF_LABEL], (noise[:, 0] < noise[:, 1]).float())
    assert 0.4 < float(pairs[keys.PREF_LABEL].mean()) < 0.6


# ------------------------------------------------------------------ ground truth accuracy
def test_ground_truth_pair_accuracy_by_hand():
    class Linear(torch.nn.Module):
        num_members, action_dim = 2, 1

        def members(self, obs, action=None):
            return torch.cat([obs + action, obs + action], -1)  # both members: s + a

    obs = torch.tensor([1.0, 0.0, 0.0, 1.0, 2.0, 2.0, 0.0, 3.0]).reshape(4, 2, 1, 1)
    act = torch.zeros(4, 2, 1, 1)
    act[3, 0] = 5.0  # learned return of pair 3: 5 vs 3 (wrong under a state-only truth)
    pairs = TensorDict({keys.OBS: obs, keys.ACTION: act}, [4])
    # truth = s: pair 0 right, pair 1 right, pair 2 a tie (skipped), pair 3 wrong -> 2/3
    acc = ground_truth_pair_accuracy(Linear(), pairs, lambda s, a=None: s[..., 0])
    assert acc == pytest.approx(2 / 3)
    assert ground_truth_pair_accuracy(Linear(), pairs[2:3], lambda s, a=None: s[..., 0]) != \
        ground_truth_pair_accuracy(Linear(), pairs[2:3], lambda s, a=None: s[..., 0])  # NaN: all ties
    with pytest.raises(KeyError, match="action"):
        ground_truth_pair_accuracy(Linear(), pairs.exclude(keys.ACTION), lambda s, a=None: s[..., 0])


# ------------------------------------------------------------------ pre-training
def test_pretraining_orders_levels_and_stores_drex_source(tmp_path):
    torch.manual_seed(0)
    env = make_toy_model_env(dt=0.25)  # true reward: -|s - (1, 0)|^2
    g = torch.Generator().manual_seed(0)
    starts = torch.tensor([[0.0, 0.5], [-0.5, -0.5]])
    demo_roll = drex_rollouts(env, GoalPolicy(), starts, noise_levels=(0.0, 0.3), rollouts_per_level=1,
                              horizon=8, generator=g)[:, 1, 0]  # slightly noisy expert demos [2, 8]
    prev = torch.cat([starts[:, None], demo_roll[keys.OBS][:, :-1]], 1)
    demos = TensorDict({keys.OBS: prev, keys.ACTION: demo_roll[keys.ACTION], keys.NEXT_OBS: demo_roll[keys.OBS]},
                       [2, 8])
    reward = RewardEnsemble(2, num_members=3, num_cells=32, depth=2)
    trainer = RewardTrainer(reward, lr=3e-3, batch_size=32, epochs=8, generator=g)
    dataset = PreferenceDataset(tmp_path / "prefs", horizon=8)
    metrics = pretrain_reward_drex(trainer, dataset, env, None, demos, rollouts_per_level=4, generator=g,
                                   bc_train_kwargs={"epochs": 100, "lr": 1e-2, "batch_size": 16})
    # 2 starts x 6 level pairs x 16 + 2 demos x 32 rollouts
    assert metrics["drex/num_pairs"] == 2 * 6 * 16 + 2 * 32
    assert metrics["drex/num_demo_pairs"] == 64 and metrics["drex/model_steps"] == 2 * 4 * 4 * 8
    assert metrics["bc/loss"] < metrics["bc/loss_initial"]
    assert metrics["drex/train_accuracy"] > 0.65  # D-REX labels are noisy: ε order is not return order
    levels = [metrics[f"drex/pred_return_eps_{e:g}"] for e in (0.0, 0.25, 0.5, 0.75)]
    assert metrics["drex/pred_return_demo"] > sum(levels) / len(levels)  # demos beat BC rollouts overall
    assert all(hi > lo for hi, lo in zip(levels[:-1], levels[1:], strict=True))  # the learned return falls with the noise
    # stored under the drex source only, and they reload
    assert dataset.counts() == {"synthetic": 0, "human": 0, "drex": 192 + 64}
    assert PreferenceDataset(tmp_path / "prefs").as_tensordict(sources=["drex"]).batch_size == torch.Size([256])
    assert PreferenceDataset(tmp_path / "prefs").as_tensordict(sources=["synthetic", "human"]).batch_size[0] == 0
    # the pre-trained reward agrees with the hidden truth on fresh model rollouts from new starts
    held = drex_rollouts(env, GoalPolicy(), torch.tensor([[0.2, 0.8], [-0.8, 0.0]]), rollouts_per_level=4,
                         horizon=8, generator=torch.Generator().manual_seed(9))
    test_pairs = rank_drex_pairs(held, generator=torch.Generator().manual_seed(9))
    truth = lambda s, a=None: -((s - torch.tensor([1.0, 0.0])) ** 2).sum(-1)  # noqa: E731
    assert ground_truth_pair_accuracy(reward, test_pairs, truth) > 0.8


def test_pretraining_validates_demos():
    env = make_toy_model_env()
    trainer = RewardTrainer(RewardEnsemble(2, num_members=1, num_cells=8, depth=1))
    demos = TensorDict({keys.OBS: torch.zeros(1, 4, 2), keys.ACTION: torch.zeros(1, 4, 2)}, [1, 4])
    with pytest.raises(KeyError, match="next"):
        pretrain_reward_drex(trainer, None, env, BCEnsemble(2, 2), demos)
    demos.set(keys.NEXT_OBS, torch.zeros(1, 4, 2))
    with pytest.raises(ValueError, match="horizon"):
        pretrain_reward_drex(trainer, None, env, BCEnsemble(2, 2), demos, horizon=3)


def test_zero_real_interaction(tmp_path):
    """After the demos are collected, D-REX pre-training never steps (or resets) the real env."""
    real = MazeEnv(seed=0, stepping="coarse", horizon=10)
    calls = {"step": 0, "reset": 0}
    step, reset = real._step, real._reset

    def counting_step(td):
        calls["step"] += 1
        return step(td)

    def counting_reset(td=None, **kw):
        calls["reset"] += 1
        return reset(td, **kw)

    real._step, real._reset = counting_step, counting_reset
    demos = collect_demos(real, ScriptedMazeDemonstrator(), num_demos=2, seed=0)
    assert calls["step"] == 20
    after_demos = dict(calls)

    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    dyn = DynamicsModel(2, 2, num_cells=16, depth=1)
    DynamicsTrainer(dyn, epochs=2, batch_size=8, generator=g).train(demos.reshape(-1))  # demo data only
    reward = RewardEnsemble(2, num_members=2, num_cells=16, depth=1)
    model_env = LearnedModelEnv(dyn, reward, action_spec=real.action_spec_unbatched)
    bc = BCEnsemble(2, 2, action_low=-2.0, action_high=2.0)
    train_bc(bc, demos, epochs=5, generator=g)
    metrics = pretrain_reward_drex(RewardTrainer(reward, epochs=1, batch_size=64, generator=g),
                                   PreferenceDataset(tmp_path / "p", horizon=10), model_env, bc, demos,
                                   rollouts_per_level=2, generator=g)
    assert metrics["drex/model_steps"] == 2 * 4 * 2 * 10
    assert calls == after_demos, f"D-REX pre-training touched the real env: {calls} vs {after_demos}"
