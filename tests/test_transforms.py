"""LearnedRewardTransform in envs, collectors (one and several processes) and replay buffers; run-folder loading."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer, Unbounded
from torchrl.envs import Compose, GymEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from moprl import keys
from moprl.algorithms import CheckpointDir
from moprl.envs import MazeEnv, maze_reward
from moprl.models import RewardEnsemble, RNDBonus
from moprl.transforms import (
    LearnedRewardTransform,
    checkpoint_architecture,
    load_run_reward,
    reward_model_id,
    reward_weight_sync_schemes,
)

TRUE = keys.NEXT_TRUE_REWARD


def _reward(action_dim=None, seed=0, obs_dim=2):
    torch.manual_seed(seed)
    return RewardEnsemble(obs_dim, action_dim, num_cells=16, depth=2)


def _maze(**kw):
    return MazeEnv(seed=0, stepping="coarse", horizon=8, **kw)


def _mean(reward, obs, action=None):
    return reward.members(obs, action).mean(-1, keepdim=True)


# ------------------------------------------------------------------ in an env
@pytest.mark.parametrize("action_dim", [None, 2])
@pytest.mark.parametrize("true_key", [None, TRUE])
def test_specs_check_and_the_reward_is_the_ensembles(action_dim, true_key):
    reward = _reward(action_dim)
    env = TransformedEnv(_maze(), LearnedRewardTransform(reward, true_reward_key=true_key))
    check_env_specs(env, seed=0)
    spec = env.full_reward_spec[keys.REWARD]
    assert isinstance(spec, Unbounded) and spec.dtype == torch.float32 and spec.shape == (1,)
    td = env.rollout(8)
    want = _mean(reward, td[keys.NEXT_OBS], td[keys.ACTION] if action_dim else None)
    assert torch.allclose(td[keys.NEXT_REWARD], want)
    if true_key is not None:  # the env's own reward, kept beside the learned one
        assert torch.allclose(td[true_key].squeeze(-1), maze_reward(td[keys.NEXT_OBS]), atol=1e-5)
        assert not torch.allclose(td[true_key], td[keys.NEXT_REWARD])
    else:
        assert keys.TRUE_REWARD not in td[keys.NEXT].keys()


def test_a_batched_env_and_a_compose_keep_the_reward_shape():
    reward = _reward()
    env = TransformedEnv(SerialEnv(2, _maze), Compose(StepCounter(), LearnedRewardTransform(reward, true_reward_key=TRUE)))
    check_env_specs(env, seed=0)
    assert env.full_reward_spec[keys.REWARD].shape == (2, 1)
    td = env.rollout(5)
    assert td[keys.NEXT_REWARD].shape == (2, 5, 1) and td[TRUE].shape == (2, 5, 1)
    assert torch.allclose(td[keys.NEXT_REWARD], _mean(reward, td[keys.NEXT_OBS]))
    assert reward_model_id(env) == "env.transform[1].reward_model"
    env.close()


def test_any_torchrl_env_gymnasium_pendulum_and_the_observation_before_the_step():
    reward = _reward(action_dim=1, obs_dim=3)
    env = TransformedEnv(GymEnv("Pendulum-v1"), LearnedRewardTransform(reward, obs_key=keys.OBS))
    check_env_specs(env, seed=0)
    td = env.rollout(6)
    assert torch.allclose(td[keys.NEXT_REWARD], _mean(reward, td[keys.OBS], td[keys.ACTION]))
    assert reward_model_id(env) == "env.transform.reward_model"


def test_disagreement_and_bonus_terms():
    reward = _reward()
    rnd = RNDBonus(2, num_cells=16, out_dim=8)
    rnd.update(torch.rand(64, 2) - 0.5, num_steps=3)
    rnd.eval()
    transform = LearnedRewardTransform(reward, disagreement_coef=0.7, bonus=rnd, bonus_coef=0.3)
    td = TransformedEnv(_maze(), transform).rollout(6)
    obs = td[keys.NEXT_OBS]
    members = reward.members(obs)
    want = members.mean(-1, keepdim=True) - 0.7 * members.std(-1, correction=0, keepdim=True)
    want = want + 0.3 * rnd.bonus(obs).unsqueeze(-1)
    assert torch.allclose(td[keys.NEXT_REWARD], want, atol=1e-6)
    assert not torch.allclose(td[keys.NEXT_REWARD], members.mean(-1, keepdim=True))


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="frame_stack=1"):
        LearnedRewardTransform(RewardEnsemble(2, num_cells=8, depth=1, frame_stack=2))
    with pytest.raises(ValueError, match="RewardEnsemble"):
        LearnedRewardTransform(torch.nn.Linear(2, 1))
    with pytest.raises(ValueError, match="under 'next'"):
        LearnedRewardTransform(_reward(), reward_key=keys.REWARD)
    with pytest.raises(ValueError, match="root key"):
        LearnedRewardTransform(_reward(2), action_key=(keys.NEXT, keys.ACTION))
    with pytest.raises(ValueError, match="bonus_coef"):
        LearnedRewardTransform(_reward(), bonus_coef=0.5)
    with pytest.raises(ValueError, match="disagreement_coef"):
        LearnedRewardTransform(_reward(), disagreement_coef=-1.0)
    with pytest.raises(ValueError, match="differ"):
        LearnedRewardTransform(_reward(), true_reward_key=keys.NEXT_REWARD)
    env = TransformedEnv(_maze(), LearnedRewardTransform(_reward(), reward_key=(keys.NEXT, "other")))
    with pytest.raises(KeyError, match="no reward entry"):
        _ = env.full_reward_spec


def test_a_single_process_collector_sees_each_reward_update_at_once():
    reward = _reward()
    env = TransformedEnv(_maze(), LearnedRewardTransform(reward))
    collector = Collector(env, None, frames_per_batch=8, total_frames=24, auto_register_policy_transforms=False)
    batches = []
    for i, batch in enumerate(collector):
        assert torch.allclose(batch[keys.NEXT_REWARD], _mean(reward, batch[keys.NEXT_OBS]))
        batches.append(batch)
        with torch.no_grad():  # a "training step": the env holds this very ensemble
            for p in reward.parameters():
                p.add_(0.5 * (i + 1))
    collector.shutdown()
    assert not torch.allclose(batches[0][keys.NEXT_REWARD], _mean(reward, batches[0][keys.NEXT_OBS]))


# ------------------------------------------------------------ in a replay buffer
def _transitions(n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        keys.OBS: torch.rand(n, 2, generator=g) - 0.5,
        keys.ACTION: torch.rand(n, 2, generator=g) * 4 - 2,
        keys.NEXT: {keys.OBS: torch.rand(n, 2, generator=g) - 0.5, keys.REWARD: torch.full((n, 1), -7.0)},
    }, [n])


@pytest.mark.parametrize("attach", ["constructor", "append_transform"])
def test_a_replay_buffer_relabels_what_it_samples_with_the_current_reward(attach):
    reward = _reward(action_dim=2)
    transform = LearnedRewardTransform(reward, true_reward_key=TRUE)
    if attach == "constructor":
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(32), batch_size=16, transform=transform)
    else:
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(32), batch_size=16)
        rb.append_transform(transform)
    rb.extend(_transitions())
    before = rb.sample()
    want = _mean(reward, before[keys.NEXT_OBS], before[keys.ACTION])
    assert torch.allclose(before[keys.NEXT_REWARD], want)
    assert (before[TRUE] == -7.0).all()  # the stored reward, kept for logging
    with torch.no_grad():
        for p in reward.parameters():
            p.mul_(-2.0)
    after = rb.sample()
    assert torch.allclose(after[keys.NEXT_REWARD], _mean(reward, after[keys.NEXT_OBS], after[keys.ACTION]))
    assert not torch.allclose(after[keys.NEXT_REWARD], _mean(_reward(action_dim=2), after[keys.NEXT_OBS],
                                                               after[keys.ACTION]))
    assert (rb.storage[:32][keys.NEXT_REWARD] == -7.0).all()  # the stored data is left as it was


def test_a_plain_replay_buffer_of_trajectories_and_a_stored_true_reward_is_kept():
    reward = _reward()
    rb = ReplayBuffer(storage=LazyTensorStorage(4), batch_size=2, transform=LearnedRewardTransform(
        reward, true_reward_key=TRUE))
    data = _transitions(24).reshape(4, 6)  # 4 trajectories of 6 steps
    data.set(TRUE, torch.full((4, 6, 1), 3.0))  # from an env that kept its own reward already
    rb.extend(data)
    batch = rb.sample()
    assert batch.batch_size == (2, 6)
    assert torch.allclose(batch[keys.NEXT_REWARD], _mean(reward, batch[keys.NEXT_OBS]))
    assert (batch[TRUE] == 3.0).all()
    with pytest.raises(KeyError, match="'next'"):
        LearnedRewardTransform(reward)(TensorDict({keys.OBS: torch.zeros(3, 2)}, [3]))


# --------------------------------------------------------- several processes
# --8<-- [start:multiprocess]
def _pendulum_reward():  # the same initial ensemble in every process
    torch.manual_seed(3)
    return RewardEnsemble(obs_dim=3, num_cells=16, depth=2)


def _pendulum_env():  # what each worker builds: its own copy of the (initial) ensemble
    return TransformedEnv(GymEnv("Pendulum-v1"), LearnedRewardTransform(_pendulum_reward()))


@pytest.mark.slow
def test_a_reward_update_reaches_the_workers_envs_through_the_weight_sync_scheme():
    reward = _pendulum_reward()
    model_id = reward_model_id(_pendulum_env())
    policy = TensorDictModule(torch.nn.Linear(3, 1), in_keys=[keys.OBS], out_keys=[keys.ACTION])
    collector = MultiSyncCollector(
        [_pendulum_env, _pendulum_env], policy, frames_per_batch=40, total_frames=-1,
        weight_sync_schemes=reward_weight_sync_schemes(reward, model_id), auto_register_policy_transforms=False)
    mine = LearnedRewardTransform(reward)
    try:
        batches = iter(collector)
        first = next(batches)
        assert torch.allclose(first[keys.NEXT_REWARD], mine.predict(first[keys.NEXT_OBS]), atol=1e-6)
        with torch.no_grad():
            for p in reward.parameters():
                p.add_(torch.randn_like(p))
        next(batches)  # the batch being collected while the weights change
        stale = next(batches)  # not pushed yet: the workers still use their old copy
        old = LearnedRewardTransform(_pendulum_reward()).predict(stale[keys.NEXT_OBS])
        assert torch.allclose(stale[keys.NEXT_REWARD], old, atol=1e-6)
        assert not torch.allclose(stale[keys.NEXT_REWARD], mine.predict(stale[keys.NEXT_OBS]), atol=1e-3)
        collector.update_policy_weights_(model_id=model_id)  # returns once every worker applied them
        next(batches)
        fresh = next(batches)
        assert torch.allclose(fresh[keys.NEXT_REWARD], mine.predict(fresh[keys.NEXT_OBS]), atol=1e-6)
        collector.update_policy_weights_(policy)  # the policy's own scheme still works beside it
    finally:
        collector.shutdown()
# --8<-- [end:multiprocess]


def test_reward_sync_schemes_need_a_path():
    with pytest.raises(ValueError, match="attribute path"):
        reward_weight_sync_schemes(_reward(), "policy")
    assert list(reward_weight_sync_schemes(_reward(), sync_policy=False)) == ["env.transform.reward_model"]
    with pytest.raises(ValueError, match="no LearnedRewardTransform"):
        reward_model_id(TransformedEnv(_maze(), StepCounter()))


# ------------------------------------------------------------ from a run folder
def test_load_run_reward_from_a_checkpoint_folder(tmp_path):
    trained = _reward(action_dim=2, seed=5)
    trained.fit_input_normalizer(torch.randn(50, 2), torch.randn(50, 2))
    CheckpointDir(tmp_path / "run" / "checkpoints").save(4, {"reward_model": trained.state_dict()})
    x, a = torch.randn(7, 2), torch.randn(7, 2)
    loaded = load_run_reward(tmp_path / "run", RewardEnsemble(2, 2, num_cells=16, depth=2))
    assert torch.equal(loaded.members(x, a), trained.members(x, a)) and not loaded.training
    with pytest.raises(ValueError, match="16 cells.*given has.*8 cells"):
        load_run_reward(tmp_path / "run", RewardEnsemble(2, 2, num_cells=8, depth=2))
    with pytest.raises(ValueError, match="not its constructor arguments"):
        load_run_reward(tmp_path / "run")
    assert checkpoint_architecture(trained.state_dict())["step_features"] == 4
    # a checkpoint that also holds the ensemble's config needs no model
    CheckpointDir(tmp_path / "other").save(1, {"reward_model": trained.state_dict(),
                                               "reward_model_config": trained.config})
    assert torch.equal(load_run_reward(tmp_path / "other").members(x, a), trained.members(x, a))


def test_load_run_reward_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no run folder"):
        load_run_reward(tmp_path / "missing")
    (tmp_path / "empty" / "checkpoints").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="no checkpoint in"):
        load_run_reward(tmp_path / "empty")
    CheckpointDir(tmp_path / "pebble").save(1, {"agent": {}})
    with pytest.raises(ValueError, match="no 'reward_model'"):
        load_run_reward(tmp_path / "pebble")
