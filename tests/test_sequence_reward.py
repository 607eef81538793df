"""Tests of moprl.models.SequenceRewardEnsemble (the LSTM sequence reward) and its Bradley-Terry training."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import set_recurrent_mode
from torchrl.modules.utils import get_primers_from_module
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from moprl import keys
from moprl.models import RewardEnsemble, SequenceRewardEnsemble
from moprl.objectives import BradleyTerryLoss
from moprl.preferences.query import QuerySelector
from moprl.preferences.trainer import RewardTrainer

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


def small(obs_shape=2, **kw) -> SequenceRewardEnsemble:
    kw = {"num_members": 3, "hidden_size": 8, "num_cells": 8} | kw
    return SequenceRewardEnsemble(obs_shape, **kw)


def order_pairs(n: int, horizon: int, g: torch.Generator) -> TensorDict:
    """Pairs of segments that each visit P=(1,0) once and Q=(0,1) once, between noise steps near 0.

    The preferred segment visits P *before* Q. Both segments of a pair hold the same
    multiset of step types, so any sum of per-step (Markov) rewards of these features
    ranks them only by the noise: chance.
    """
    obs = 0.1 * torch.randn(n, 2, horizon, 2, generator=g)
    steps = torch.stack([torch.randperm(horizon, generator=g)[:2] for _ in range(2 * n)]).view(n, 2, 2)
    early, late = steps.min(-1).values, steps.max(-1).values
    first_is_p_first = torch.rand(n, generator=g) < 0.5
    p_first = torch.stack([first_is_p_first, ~first_is_p_first], 1)  # [n, 2]: which segment visits P first
    t_p = torch.where(p_first, early, late)
    t_q = torch.where(p_first, late, early)
    rows, seg = torch.arange(n)[:, None].expand(n, 2), torch.arange(2)[None].expand(n, 2)
    obs[rows, seg, t_p] = torch.tensor([1.0, 0.0])
    obs[rows, seg, t_q] = torch.tensor([0.0, 1.0])
    return TensorDict(
        {keys.OBS: obs, keys.PREF_LABEL: first_is_p_first.float(), keys.PREF_MASK: torch.ones(n, dtype=torch.bool)},
        [n],
    )


def step_through(reward: SequenceRewardEnsemble, obs: torch.Tensor, is_init: torch.Tensor | None = None):
    """Runs ``reward`` in step mode over ``obs [B, T, F]``, carrying the state as an env would."""
    b, t = obs.shape[:2]
    td = TensorDict({}, [b])
    out = []
    for i in range(t):
        td.set(keys.OBS, obs[:, i])
        if is_init is not None:
            td.set(keys.IS_INIT, is_init[:, i, None])
        reward(td)
        out.append(td[keys.REWARD_MEMBERS])
        td = TensorDict(
            {keys.REWARD_STATE_H: td[keys.NEXT_REWARD_STATE_H], keys.REWARD_STATE_C: td[keys.NEXT_REWARD_STATE_C]},
            [b],
        )
    return torch.stack(out, 1)


# ------------------------------------------------------------------ learning
def test_learns_an_order_dependent_preference_that_a_markov_reward_cannot():
    g = torch.Generator().manual_seed(0)
    train, held_out = order_pairs(200, 8, g), order_pairs(200, 8, g)
    torch.manual_seed(0)
    reward = SequenceRewardEnsemble(2, num_members=2, hidden_size=16, num_cells=16)
    trainer = RewardTrainer(reward, lr=1e-2, batch_size=32, epochs=12, generator=torch.Generator().manual_seed(1))
    before = trainer.evaluate(train)["eval/loss"]
    metrics = trainer.train(train)
    after = trainer.evaluate(held_out)
    assert metrics["train/loss"] < 0.3 * before
    assert after["eval/accuracy"] > 0.85, after
    # the control: a per-step reward of the same features stays near chance on the same data
    torch.manual_seed(0)
    markov = RewardEnsemble(2, num_members=2, num_cells=16, depth=2)
    RewardTrainer(markov, lr=1e-2, batch_size=32, epochs=12, generator=torch.Generator().manual_seed(1)).train(train)
    assert RewardTrainer(markov).evaluate(held_out)["eval/accuracy"] < 0.7


def test_frames_train_through_the_trainer_kept_uint8():
    """Frames [N, 2, H, 1, 8, 8]: the preferred segment has its bright pixel in the left half more often."""
    g = torch.Generator().manual_seed(0)
    n, h = 60, 4
    frames = torch.zeros(n, 2, h, 1, 8, 8, dtype=torch.uint8)
    col = torch.randint(0, 8, (n, 2, h), generator=g)
    row = torch.randint(0, 8, (n, 2, h), generator=g)
    frames[torch.arange(n)[:, None, None], torch.arange(2)[None, :, None], torch.arange(h)[None, None], 0, row,
           col] = 255
    left = (col < 4).sum(-1)
    label = (left[:, 0] > left[:, 1]).float()
    label[left[:, 0] == left[:, 1]] = 0.5
    pairs = TensorDict({keys.OBS: frames, keys.PREF_LABEL: label, keys.PREF_MASK: torch.ones(n, dtype=torch.bool)},
                       [n])
    torch.manual_seed(0)
    reward = small((1, 8, 8), num_members=2, conv_channels=(4, 8))
    trainer = RewardTrainer(reward, lr=1e-2, batch_size=20, epochs=15, generator=torch.Generator().manual_seed(0))
    assert trainer._tensors(pairs)["obs"].dtype == torch.uint8  # no float copy of the data set
    before = trainer.evaluate(pairs)["eval/loss"]
    trainer.train(pairs)
    assert trainer.evaluate(pairs)["eval/loss"] < 0.8 * before


def test_bt_loss_trains_each_member_on_its_own_batch():
    reward = small(num_members=2)
    g = torch.Generator().manual_seed(0)
    pairs = order_pairs(6, 5, g)
    each = TensorDict({keys.OBS: torch.stack([pairs[keys.OBS], pairs[keys.OBS].flip(1)]),
                       keys.PREF_LABEL: torch.stack([pairs[keys.PREF_LABEL], 1 - pairs[keys.PREF_LABEL]]),
                       keys.PREF_MASK: torch.ones(2, 6, dtype=torch.bool)}, [2, 6])
    out = BradleyTerryLoss(reward, l2_penalty=0.1, per_member_batches=True)(each)
    (out["loss_bt"] + out["loss_l2"]).backward()
    assert all(p.grad is not None for p in (p for m in reward.nets for p in m.lstm.parameters()))
    # member 1 on the flipped pairs: members_each equals members on each member's own input
    obs = each[keys.OBS]
    assert torch.allclose(reward.members_each(obs)[1], reward.members(obs[1])[..., 1])


# ------------------------------------------------------------- step vs sequence
@pytest.mark.parametrize("num_layers", [1, 2])
def test_step_mode_equals_sequence_mode(num_layers):
    torch.manual_seed(0)
    reward = small(num_layers=num_layers)
    obs = torch.randn(4, 7, 2)
    seq = reward.members(obs)
    assert torch.allclose(step_through(reward, obs), seq, atol=1e-6)
    # and forward under set_recurrent_mode(True) gives the same rewards and the final state at the last step
    td = TensorDict({keys.OBS: obs}, [4, 7])
    with set_recurrent_mode(True):
        reward(td)
    assert torch.allclose(td[keys.REWARD_MEMBERS], seq)
    assert torch.allclose(td[keys.REWARD_HAT], seq.mean(-1, keepdim=True))
    state = td[keys.NEXT_REWARD_STATE_H]
    assert state.shape == (4, 7, 3, num_layers, 8) and not state[:, :-1].any() and state[:, -1].abs().sum() > 0
    # continuing the sequence from that state equals the longer sequence
    more = torch.randn(4, 3, 2)
    cont = TensorDict({keys.OBS: more, keys.REWARD_STATE_H: torch.zeros(4, 3, 3, num_layers, 8),
                       keys.REWARD_STATE_C: torch.zeros(4, 3, 3, num_layers, 8)}, [4, 3])
    cont[keys.REWARD_STATE_H][:, 0] = state[:, -1]
    cont[keys.REWARD_STATE_C][:, 0] = td[keys.NEXT_REWARD_STATE_C][:, -1]
    with set_recurrent_mode(True):
        reward(cont)
    assert torch.allclose(cont[keys.REWARD_MEMBERS], reward.members(torch.cat([obs, more], 1))[:, 7:], atol=1e-6)


def test_step_mode_with_actions_equals_sequence_mode():
    torch.manual_seed(0)
    reward = small(action_dim=2, num_members=2)
    obs, act = torch.randn(3, 5, 2), torch.randn(3, 5, 2)
    seq = reward.members(obs, act)
    td, out = TensorDict({}, [3]), []
    for t in range(5):
        td.update({keys.OBS: obs[:, t], keys.ACTION: act[:, t]})
        out.append(reward(td)[keys.REWARD_MEMBERS])
        td = TensorDict({keys.REWARD_STATE_H: td[keys.NEXT_REWARD_STATE_H],
                         keys.REWARD_STATE_C: td[keys.NEXT_REWARD_STATE_C]}, [3])
    assert torch.allclose(torch.stack(out, 1), seq, atol=1e-6)
    assert not torch.allclose(reward.members(obs, act.flip(0)), seq)  # the action matters


def test_recurrent_state_resets_at_episode_start():
    torch.manual_seed(0)
    reward = small()
    obs = torch.randn(4, 8, 2)
    is_init = torch.zeros(4, 8, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[:2, 5] = True  # a new episode starts at step 5 in rows 0 and 1
    seq = reward.members(obs, is_init=is_init)
    assert torch.allclose(seq[:2, 5:], reward.members(obs[:2, 5:]), atol=1e-6)  # as if it began there
    assert torch.allclose(seq[2:], reward.members(obs[2:]), atol=1e-6)
    assert not torch.allclose(seq[:2, 5:], reward.members(obs[:2])[:, 5:])
    # step mode: is_init zeroes the carried state, exactly as the sequence mode resets
    assert torch.allclose(step_through(reward, obs, is_init), seq, atol=1e-6)
    # a non-zero incoming state is ignored where is_init is True, and used where it is False
    state = {k: torch.randn(4, *reward.state_shape) for k in reward.state_keys}
    fresh = reward(TensorDict({keys.OBS: obs[:, 0]}, [4]))[keys.REWARD_MEMBERS]
    reset = reward(TensorDict({keys.OBS: obs[:, 0], keys.IS_INIT: torch.ones(4, 1, dtype=torch.bool), **state},
                              [4]))[keys.REWARD_MEMBERS]
    carried = reward(TensorDict({keys.OBS: obs[:, 0], keys.IS_INIT: torch.zeros(4, 1, dtype=torch.bool), **state},
                                [4]))[keys.REWARD_MEMBERS]
    assert torch.allclose(reset, fresh) and not torch.allclose(carried, fresh)


# ------------------------------------------------------------------ shapes
def test_shapes_for_e_members():
    reward = small(num_members=4, num_layers=2)
    assert reward.members(torch.randn(5, 2, 6, 2)).shape == (5, 2, 6, 4)
    assert reward.returns(torch.randn(5, 2, 6, 2)).shape == (5, 2, 4)
    assert reward.members(torch.randn(6, 2)).shape == (6, 4)  # one segment [T, F]
    assert reward.members_each(torch.randn(4, 5, 6, 2)).shape == (4, 5, 6)
    td = TensorDict({keys.OBS: torch.randn(3, 2, 2)}, [3, 2])  # step mode, batch [3, 2]
    reward(td)
    assert td[keys.REWARD_HAT].shape == (3, 2, 1) and td[keys.REWARD_MEMBERS].shape == (3, 2, 4)
    assert td[keys.NEXT_REWARD_STATE_H].shape == td[keys.NEXT_REWARD_STATE_C].shape == (3, 2, 4, 2, 8)
    pairs = TensorDict({keys.OBS: torch.randn(5, 2, 6, 2)}, [5, 2, 6])
    assert reward.trajectory_returns(pairs).shape == (5, 2, 4)
    frames = small((1, 12, 12), num_members=2, conv_channels=(4,))
    x = torch.randint(0, 256, (3, 5, 1, 12, 12), dtype=torch.uint8)
    assert frames.members(x).shape == (3, 5, 2) and frames.members(x).dtype == torch.float32
    assert torch.allclose(frames.members(x), frames.members(x.float() / 255))  # uint8 is scaled by 1/255


def test_query_selector_scores_with_the_sequence_reward():
    reward = small()
    cands = TensorDict({keys.OBS: torch.randn(8, 5, 2), keys.START_ID: torch.zeros(8, dtype=torch.long)}, [8])
    sel = QuerySelector(reward, pool_size=10, num_queries=3, generator=0)
    assert torch.allclose(sel.candidate_returns(cands), reward.returns(cands[keys.OBS]))
    pairs = sel.select(cands)
    assert pairs[keys.INFO_GAIN].shape == (3,) and (pairs[keys.INFO_GAIN] >= 0).all()


# ------------------------------------------------------------- env and primer
def test_primer_adds_the_state_specs_and_the_rollout_matches_sequence_mode():
    torch.manual_seed(0)
    reward = small(7)
    primer = reward.make_tensordict_primer()
    found = get_primers_from_module(TensorDictSequential(reward))  # one primer: the members' LSTMs are hidden
    assert set(found.primers.keys()) == set(reward.state_keys)
    env = TransformedEnv(ContinuousActionVecMockEnv(), InitTracker())
    env.append_transform(primer)
    check_env_specs(env)
    for k in reward.state_keys:
        assert env.observation_spec[k].shape == reward.state_shape
    td = env.reset()
    assert not td[keys.REWARD_STATE_H].any() and td[keys.IS_INIT].all()
    policy = TensorDictSequential(
        reward, TensorDictModule(lambda x: torch.tanh(x[..., :7]), in_keys=[keys.OBS], out_keys=[keys.ACTION])
    )
    with torch.no_grad():
        rollout = env.rollout(6, policy, break_when_any_done=False)
        assert torch.allclose(rollout[keys.REWARD_MEMBERS], reward.members(rollout[keys.OBS]), atol=1e-5)


def test_latent_model_env_carries_the_state_step_by_step():
    """In the video model's latent env, the stepped rewards equal the sequence mode on the reached latents."""
    from torchrl.data import Bounded

    from moprl.envs.latent_model_env import LatentModelEnv
    from moprl.models.latent import LatentVideoModel

    torch.manual_seed(0)
    model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
    reward = small(12, num_members=2, obs_key=keys.LATENT, out_key=keys.REWARD)
    env = LatentModelEnv(model, reward, Bounded(-1.0, 1.0, shape=(2,)), num_members=2)
    with torch.no_grad():
        td = env.reset(TensorDict({keys.LATENT: torch.randn(3, 12)}, [3]))
        assert td[keys.REWARD_STATE_H].shape == (3, *reward.state_shape)
        rollout = env.rollout(5, tensordict=td, auto_reset=False)
        reached = rollout[keys.NEXT, keys.LATENT]
        assert torch.allclose(rollout[keys.NEXT, keys.REWARD_MEMBERS], reward.members(reached), atol=1e-5)
        latents, _, members = env.imagine(torch.randn(3, 12), torch.rand(3, 4, 5, 2) * 2 - 1)
        assert torch.allclose(members, reward.members(latents), atol=1e-5)


# ------------------------------------------------------------------ save/load
def test_save_load_round_trip(tmp_path):
    torch.manual_seed(0)
    reward = small(3, action_dim=1, num_layers=2, obs_key=("agent", "obs"),
                   state_keys=(("agent", "h"), ("agent", "c")))
    reward.fit_input_normalizer(torch.randn(50, 3) * 4 + 1, torch.randn(50, 1))
    reward.save(tmp_path / "r.pt")
    loaded = SequenceRewardEnsemble.load(tmp_path / "r.pt")
    assert loaded.config == reward.config and loaded.next_state_keys == (("next", "agent", "h"), ("next", "agent", "c"))
    obs, act = torch.randn(2, 5, 3), torch.randn(2, 5, 1)
    assert torch.equal(loaded.members(obs, act), reward.members(obs, act))
    frames = small((1, 8, 8), num_members=2, conv_channels=(4, 4))
    frames.save(tmp_path / "f.pt")
    x = torch.randint(0, 256, (2, 3, 1, 8, 8), dtype=torch.uint8)
    assert torch.equal(SequenceRewardEnsemble.load(tmp_path / "f.pt").members(x), frames.members(x))
    # a deep copy (as collectors and EnsembleModule make) runs on its own weights, through its own LSTMModules
    twin = copy.deepcopy(reward)
    assert twin.nets[0]._module[0].lstm is twin.nets[0].lstm is not reward.nets[0].lstm
    with torch.no_grad():
        twin.nets[0].lstm.weight_hh_l0.add_(1.0)
    assert not torch.allclose(twin.members(obs, act)[..., 0], reward.members(obs, act)[..., 0])
    RewardEnsemble(2, num_cells=4, depth=1).save(tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a SequenceRewardEnsemble"):
        SequenceRewardEnsemble.load(tmp_path / "other.pt")


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obs_shape": 0}, "obs_shape must be a positive int"),
        ({"obs_shape": (2, 3)}, r"obs_shape must be an int .* or \(C, H, W\)"),
        ({"obs_shape": (1, 0, 4)}, "obs_shape's H must be a positive int"),
        ({"num_members": 0}, "num_members must be a positive int"),
        ({"hidden_size": -1}, "hidden_size must be a positive int"),
        ({"num_layers": 0}, "num_layers must be a positive int"),
        ({"num_cells": 0}, "num_cells must be a positive int"),
        ({"action_dim": 0}, "action_dim must be a positive int"),
        ({"conv_channels": ()}, "conv_channels must name at least one"),
        ({"state_keys": ("h",)}, "state_keys and next_state_keys must each name two keys"),
    ],
)
def test_bad_construction(kwargs, match):
    args = {"obs_shape": 2} | kwargs
    with pytest.raises(ValueError, match=match):
        SequenceRewardEnsemble(args.pop("obs_shape"), **args)


def test_bad_inputs():
    reward = small()
    with pytest.raises(ValueError, match=r"'observation' must be shaped \[\*, \.\.\., 2\], got \(4, 5, 3\)"):
        reward.members(torch.randn(4, 5, 3))
    with pytest.raises(ValueError, match="must be shaped"):
        reward.members(torch.randn(2))  # no time dim
    with pytest.raises(TypeError, match="floating-point"):
        reward.members(torch.zeros(4, 5, 2, dtype=torch.long))
    with pytest.raises(ValueError, match="leading dim of 3 members"):
        reward.members_each(torch.randn(2, 4, 5, 2))
    with pytest.raises(ValueError, match="is_init must be a bool tensor"):
        reward.members(torch.randn(4, 5, 2), is_init=torch.zeros(4, 5))
    with pytest.raises(ValueError, match=r"must be shaped \[\.\.\., 2\], got \(4, 3\)"):
        reward(TensorDict({keys.OBS: torch.randn(4, 3)}, [4]))
    with pytest.raises(KeyError, match="needs key 'observation'"):
        reward(TensorDict({}, [4]))
    with pytest.raises(ValueError, match=r"'reward_state_h' must be shaped \[4, 3, 1, 8\]"):
        reward(TensorDict({keys.OBS: torch.randn(4, 2), keys.REWARD_STATE_H: torch.zeros(4, 1, 8),
                           keys.REWARD_STATE_C: torch.zeros(4, 1, 8)}, [4]))
    with pytest.raises(KeyError, match="only one of its state keys"):
        reward(TensorDict({keys.OBS: torch.randn(4, 2), keys.REWARD_STATE_H: torch.zeros(4, 3, 1, 8)}, [4]))
    with pytest.raises(ValueError, match="time batch dim"), set_recurrent_mode(True):
        reward(TensorDict({keys.OBS: torch.randn(2)}, []))
    with pytest.raises(ValueError, match="reads the action"):
        small(action_dim=1).members(torch.randn(4, 5, 2))
    frames = small((1, 8, 8), conv_channels=(4,))
    with pytest.raises(ValueError, match=r"must be shaped \[\*, \.\.\., 1, 8, 8\]"):
        frames.members(torch.zeros(2, 3, 1, 8, 9, dtype=torch.uint8))
    with pytest.raises(TypeError, match="uint8 or floating point"):
        frames.members(torch.zeros(2, 3, 1, 8, 8, dtype=torch.int32))
    with pytest.raises(ValueError, match="frames are scaled"):
        frames.fit_input_normalizer(torch.zeros(2, 1, 8, 8))
    trainer = RewardTrainer(reward)
    bad = TensorDict({keys.OBS: torch.randn(4, 2, 5, 3), keys.PREF_LABEL: torch.ones(4),
                      keys.PREF_MASK: torch.ones(4, dtype=torch.bool)}, [4])
    with pytest.raises(ValueError, match=r"must be shaped \[N, 2, H, 2\]"):
        trainer.train(bad)
    with pytest.raises(ValueError, match=r"must be shaped \[B, 2, H, obs_dim\]"):
        BradleyTerryLoss(reward)(bad.set(keys.OBS, torch.randn(4, 2, 5)))
