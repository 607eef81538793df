"""LearnedModelEnv and OracleReward: specs, reset from states, steps against hand computation."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import check_env_specs

from moprl import keys
from moprl.envs.ground_truth import maze_reward
from moprl.envs.model_env import LearnedModelEnv
from moprl.models.oracle import OracleReward
from moprl.testing import NormBonus, PointMassDynamics, QuadraticReward, make_toy_model_env


def _env(**kw) -> LearnedModelEnv:
    kw.setdefault("num_members", 3)
    return make_toy_model_env(goal=(1.0, 0.0), dt=0.25, **kw)


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_check_env_specs_any_batch(batch):
    env = _env(rnd_weight=0.1)
    td = env.reset(TensorDict({keys.OBS: torch.zeros(*batch, 2)}, batch_size=batch))
    assert td.batch_size == torch.Size(batch)
    out = env.rollout(3, tensordict=td, auto_reset=False)
    assert out[keys.NEXT_REWARD].shape == (*batch, 3, 1)
    assert out[keys.NEXT, keys.REWARD_MEMBERS].shape == (*batch, 3, 3)
    assert not out[keys.NEXT_DONE].any()
    check_env_specs(env)


def test_reward_spec_declares_both_rewards():
    env = _env()
    spec = env.full_reward_spec
    assert spec[keys.REWARD].shape == (1,)
    assert spec[keys.REWARD_MEMBERS].shape == (3,)


def test_reset_keeps_given_state_and_falls_back():
    env = _env()
    s0 = torch.tensor([[0.3, -0.2], [1.0, 2.0]])
    td = env.reset(TensorDict({keys.OBS: s0}, batch_size=[2]))
    torch.testing.assert_close(td[keys.OBS], s0)
    assert td[keys.OBS].data_ptr() != s0.data_ptr()  # not aliased
    zeros = env.reset(TensorDict({}, batch_size=[5]))
    assert torch.equal(zeros[keys.OBS], torch.zeros(5, 2))
    pool = torch.tensor([[7.0, 7.0], [8.0, 8.0]])
    env2 = LearnedModelEnv(
        PointMassDynamics(),
        QuadraticReward(),
        Bounded(-1.0, 1.0, shape=(2,)),
        start_states=pool,
        generator=torch.Generator().manual_seed(0),
    )
    sampled = env2.reset(TensorDict({}, batch_size=[6]))[keys.OBS]
    assert all(any(torch.equal(row, p) for p in pool) for row in sampled)


def test_reset_checks_shape_and_names_key():
    env = _env()
    with pytest.raises(ValueError, match=keys.OBS):
        env.reset(TensorDict({keys.OBS: torch.zeros(2, 3)}, batch_size=[2]))


def test_step_matches_hand_computation():
    lam = 0.5
    env = _env(rnd_weight=lam)
    s = torch.tensor([[0.0, 1.0]])
    a = torch.tensor([[1.0, -1.0]])
    td = env.reset(TensorDict({keys.OBS: s}, batch_size=[1]))
    td.set(keys.ACTION, a)
    out = env.step(td)
    nxt = s + 0.25 * a  # (0.25, 0.75)
    torch.testing.assert_close(out[keys.NEXT_OBS], nxt)
    dist = (nxt - torch.tensor([1.0, 0.0])).pow(2).sum()  # 0.5625 + 0.5625
    members = -dist * torch.tensor([1.0, 1.1, 1.2])
    torch.testing.assert_close(out[keys.NEXT, keys.REWARD_MEMBERS][0], members)
    planning = members.mean() + lam * nxt.norm()
    torch.testing.assert_close(out[keys.NEXT_REWARD][0, 0], planning)
    # the input keys are not overwritten
    torch.testing.assert_close(out[keys.OBS], s)


def test_imagine_matches_rollout():
    env = _env(rnd_weight=0.2)
    gen = torch.Generator().manual_seed(0)
    s0 = torch.randn(3, 2, generator=gen)
    actions = torch.rand(3, 5, 4, 2, generator=gen) * 2 - 1  # [B, K, H, A]
    obs, rew, mem = env.imagine(s0, actions)
    assert obs.shape == (3, 5, 4, 2) and rew.shape == (3, 5, 4) and mem.shape == (3, 5, 4, 3)
    start = TensorDict({keys.OBS: s0.unsqueeze(1).expand(3, 5, 2).clone()}, batch_size=[3, 5])
    step = [0]

    def policy(td):
        td.set(keys.ACTION, actions[..., step[0], :])
        step[0] += 1
        return td

    ro = env.rollout(4, policy=policy, tensordict=start, auto_reset=False)
    torch.testing.assert_close(ro[keys.NEXT_OBS], obs)
    torch.testing.assert_close(ro[keys.NEXT_REWARD][..., 0], rew)
    torch.testing.assert_close(ro[keys.NEXT, keys.REWARD_MEMBERS], mem)
    # the obs is the state *after* each action: cumulative sum of dt * a
    torch.testing.assert_close(obs, s0[:, None, None] + 0.25 * actions.cumsum(-2))


def test_imagine_checks_shapes():
    env = _env()
    with pytest.raises(ValueError, match=keys.OBS):
        env.imagine(torch.zeros(2, 3), torch.zeros(2, 4, 2))
    with pytest.raises(ValueError, match=keys.ACTION):
        env.imagine(torch.zeros(2, 2), torch.zeros(2, 4, 3))
    with pytest.raises(ValueError, match="leading dims"):
        env.imagine(torch.zeros(2, 2), torch.zeros(3, 4, 4, 2))


def test_constructor_validation():
    dyn, rew, spec = PointMassDynamics(), QuadraticReward(), Bounded(-1.0, 1.0, shape=(2,))
    with pytest.raises(ValueError, match="rnd_weight"):
        LearnedModelEnv(dyn, rew, spec, rnd_weight=-1.0)
    with pytest.raises(ValueError, match="action_spec"):
        LearnedModelEnv(dyn, rew, Bounded(-1.0, 1.0, shape=(3, 2)))
    with pytest.raises(ValueError, match="start_states"):
        LearnedModelEnv(dyn, rew, spec, start_states=torch.zeros(4, 3))
    with pytest.raises(ValueError, match="rnd"):
        LearnedModelEnv(dyn, rew, spec, rnd=torch.nn.Linear(2, 1))
    env = LearnedModelEnv(dyn, rew, spec, rnd=NormBonus(), rnd_weight=0.1)
    with pytest.raises(ValueError, match="rnd_weight"):
        env.rnd_weight = -0.5
    env.rnd_weight = 0.3
    assert env.world_model.rnd_weight == 0.3


def test_custom_keys():
    env = LearnedModelEnv(
        PointMassDynamics(),
        QuadraticReward(),
        Bounded(-1.0, 1.0, shape=(2,)),
        obs_key="pos",
        action_key="force",
        reward_key="r",
        members_key="rm",
    )
    td = env.reset(TensorDict({"pos": torch.ones(2, 2)}, batch_size=[2]))
    td.set("force", torch.ones(2, 2))
    out = env.step(td)
    assert set(out["next"].keys()) >= {"pos", "r", "rm"}
    check_env_specs(env)


def test_oracle_reward_contract_and_autocast():
    oracle = OracleReward(maze_reward)
    assert oracle.num_members == 1 and oracle.action_dim is None
    s = torch.tensor([[0.25, -0.25], [0.0, 0.0]])
    torch.testing.assert_close(oracle.members(s)[..., 0], maze_reward(s))
    td = oracle(TensorDict({keys.OBS: s}, batch_size=[2]))
    assert td[keys.REWARD_HAT].shape == (2, 1) and td[keys.REWARD_MEMBERS].shape == (2, 1)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = oracle.members(s.bfloat16())
    assert out.dtype == torch.float32
    bad = OracleReward(lambda s, a: s)
    with pytest.raises(ValueError, match="shape"):
        bad.members(s)
    with pytest.raises(ValueError, match="action_dim"):
        OracleReward(maze_reward, uses_action=True)


def test_oracle_in_model_env():
    env = LearnedModelEnv(
        PointMassDynamics(dt=0.05), OracleReward(maze_reward), Bounded(-2.0, 2.0, shape=(2,))
    )
    obs, rew, mem = env.imagine(torch.tensor([[0.2, -0.2]]), torch.ones(1, 2, 2))
    torch.testing.assert_close(rew, maze_reward(obs))
    assert mem.shape == (1, 2, 1)
