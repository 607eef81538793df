"""Tests of moprl.preferences.trainer.RewardTrainer."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.models import RewardEnsemble
from moprl.preferences.trainer import RewardTrainer

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


def make_pairs(n: int, seed: int = 0, horizon: int = 5) -> TensorDict:
    """Pairs of 1-D trajectories; the true per-step reward is -(x - 0.7)^2."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 2, horizon, 1, generator=g)
    ret = -((obs - 0.7) ** 2).sum((-1, -2))
    label = (ret[:, 0] > ret[:, 1]).float()
    return TensorDict(
        {keys.OBS: obs, keys.PREF_LABEL: label, keys.PREF_MASK: torch.ones(n, dtype=torch.bool)}, [n]
    )


def test_learns_and_generalises():
    torch.manual_seed(0)
    reward = RewardEnsemble(1, num_members=3, num_cells=32, depth=2)
    trainer = RewardTrainer(
        reward,
        lr=3e-3,
        batch_size=10,
        epochs=15,
        l2_penalty=1e-3,
        holdout_fraction=0.2,
        generator=torch.Generator().manual_seed(0),
    )
    before = trainer.evaluate(make_pairs(200, seed=1))
    metrics = trainer.train(make_pairs(150))
    after = trainer.evaluate(make_pairs(200, seed=1))
    assert set(metrics) >= {"train/loss", "train/accuracy", "eval/accuracy", "eval/loss"}
    assert metrics["train/num_pairs"] == 120
    assert after["eval/loss"] < 0.7 * before["eval/loss"]
    assert after["eval/accuracy"] > 0.85 and metrics["eval/accuracy"] > 0.8


def test_members_trained_on_own_bootstrap():
    torch.manual_seed(0)
    reward = RewardEnsemble(1, num_members=3, num_cells=16, depth=1)
    # identical members: only the bootstrap resamples (and batch orders) can make them differ
    first = reward.net.members[0].state_dict()
    for m in reward.net.members[1:]:
        m.load_state_dict(first)
    x = torch.rand(50, 1)
    m0 = reward.members(x)
    assert torch.allclose(m0[:, 0], m0[:, 1])
    trainer = RewardTrainer(reward, lr=1e-2, epochs=3, generator=torch.Generator().manual_seed(0))
    trainer.train(make_pairs(40))
    out = reward.members(x)
    assert not torch.allclose(out[:, 0], out[:, 1], atol=1e-4)
    assert not torch.allclose(out[:, 1], out[:, 2], atol=1e-4)


def test_skipped_pairs_are_dropped_and_all_masked_refused():
    reward = RewardEnsemble(1, num_members=2, num_cells=8, depth=1)
    trainer = RewardTrainer(reward, epochs=1)
    pairs = make_pairs(20)
    pairs[keys.PREF_MASK][:5] = False
    pairs[keys.PREF_LABEL][:5] = float("nan")  # skipped pairs may carry anything
    metrics = trainer.train(pairs)
    assert metrics["train/num_pairs"] == 15 and math.isfinite(metrics["train/loss"])
    pairs[keys.PREF_MASK][:] = False
    with pytest.raises(ValueError, match="masked"):
        trainer.train(pairs)
    assert math.isnan(trainer.evaluate(pairs)["eval/accuracy"])


def test_refuses_nan_in_answered_pairs():
    trainer = RewardTrainer(RewardEnsemble(1, num_members=2, num_cells=8, depth=1), epochs=1)
    pairs = make_pairs(10)
    pairs[keys.OBS][2, 0, 1] = float("inf")
    with pytest.raises(ValueError, match="1 of 10 rows"):
        trainer.train(pairs)


def test_pairs_with_full_batch_dims_and_ties():
    reward = RewardEnsemble(1, num_members=2, num_cells=8, depth=1)
    trainer = RewardTrainer(reward, epochs=1, batch_size=4)
    flat = make_pairs(12)
    flat[keys.PREF_LABEL][0] = 0.5
    big = TensorDict(
        {
            keys.OBS: flat[keys.OBS],
            keys.PREF_LABEL: flat[keys.PREF_LABEL].reshape(12, 1, 1).expand(12, 2, 5).clone(),
            keys.PREF_MASK: flat[keys.PREF_MASK].reshape(12, 1, 1).expand(12, 2, 5).clone(),
        },
        [12, 2, 5],
    )
    assert trainer.train(big)["train/num_pairs"] == 12


def test_state_dict_round_trip_keeps_optimizer(tmp_path):
    reward = RewardEnsemble(1, num_members=2, num_cells=8, depth=1)
    trainer = RewardTrainer(reward, epochs=2)
    trainer.train(make_pairs(20))
    state = trainer.state_dict()
    torch.save(state, tmp_path / "t.pt")
    other = RewardTrainer(reward, epochs=2)
    other.load_state_dict(torch.load(tmp_path / "t.pt", weights_only=True))
    assert other.num_updates == trainer.num_updates > 0
    assert other.optimizer.state_dict()["state"].keys() == trainer.optimizer.state_dict()["state"].keys()


def test_argument_validation():
    reward = RewardEnsemble(1, num_cells=8, depth=1)
    with pytest.raises(ValueError, match="holdout_fraction"):
        RewardTrainer(reward, holdout_fraction=1.0)
    with pytest.raises(ValueError, match="batch_size"):
        RewardTrainer(reward, batch_size=0)
    with pytest.raises(ValueError, match="reward_model"):
        RewardTrainer(torch.nn.Linear(1, 1))


def _mixed_scale_pairs(n: int, seed: int) -> TensorDict:
    """Pairs over (offset in centimetres, an irrelevant newton-scale feature); the reward is -|offset|."""
    g = torch.Generator().manual_seed(seed)
    d = (torch.rand(n, 2, 5, 1, generator=g) * 2 - 1) * 0.05 + 0.02
    f = torch.rand(n, 2, 5, 1, generator=g) * 10
    ret = -d.abs().sum((-1, -2))
    return TensorDict(
        {keys.OBS: torch.cat([d, f], -1), keys.PREF_LABEL: (ret[:, 0] > ret[:, 1]).float(),
         keys.PREF_MASK: torch.ones(n, dtype=torch.bool)},
        [n],
    )


def test_input_normalizer_makes_mixed_scale_features_learnable():
    # the itch task's state: tip offsets of a few cm beside a contact force in newtons
    accuracy = {}
    for norm in (False, True):
        torch.manual_seed(0)
        reward = RewardEnsemble(2, num_cells=32, depth=2)
        train = _mixed_scale_pairs(60, 0)
        if norm:
            reward.fit_input_normalizer(train.get(keys.OBS).reshape(-1, 2))
        trainer = RewardTrainer(reward, lr=1e-3, batch_size=10, epochs=30, generator=torch.Generator().manual_seed(0))
        trainer.train(train)
        accuracy[norm] = trainer.evaluate(_mixed_scale_pairs(300, 100))["eval/accuracy"]
    assert accuracy[True] > 0.8 and accuracy[True] > accuracy[False] + 0.15


def test_without_bootstrap_every_member_trains_on_every_pair():
    # one-step pairs of random 8-D points with random labels: easy to fit, and a member ranks a pair
    # right only by having trained on it
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(12, 2, 1, 8, generator=g)
    label = (torch.rand(12, generator=g) > 0.5).float()
    pairs = TensorDict({keys.OBS: obs, keys.PREF_LABEL: label, keys.PREF_MASK: torch.ones(12, dtype=torch.bool)}, [12])
    worst = {}
    for bootstrap in (True, False):
        torch.manual_seed(0)
        reward = RewardEnsemble(8, num_members=3, num_cells=32, depth=2)
        RewardTrainer(reward, lr=1e-2, batch_size=4, epochs=100, bootstrap=bootstrap,
                      generator=torch.Generator().manual_seed(0)).train(pairs)
        with torch.no_grad():
            ret = reward.returns(obs)  # [12, 2, E]
        right = ((ret[:, 0] > ret[:, 1]).float() == label[:, None]).float()
        worst[bootstrap] = float(right.mean(0).min())  # the worst member's accuracy on all 12 pairs
    assert worst[False] == 1.0  # every member fit every pair
    assert worst[True] < 1.0  # a bootstrap resample leaves pairs out
