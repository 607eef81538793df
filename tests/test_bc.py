"""Tests of moprl.pretrain.bc: the behaviour-cloning ensemble and its training."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.pretrain.bc import BCEnsemble, train_bc

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


def make_demos(k: int = 4, t: int = 15, seed: int = 0) -> TensorDict:
    """Demos of a linear expert a = clip(3 * (goal - s), ±2) on 2-D states."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(k, t, 2, generator=g) * 0.6 - 0.3
    act = (3.0 * (torch.tensor([0.25, -0.25]) - obs)).clamp(-2.0, 2.0)
    return TensorDict({keys.OBS: obs, keys.ACTION: act}, [k, t])


def test_shapes_bounds_and_defaults():
    bc = BCEnsemble(2, 2, action_low=-2.0, action_high=torch.tensor([2.0, 1.0]))
    assert bc.num_members == 5 and len(bc.net.members) == 5
    assert bc.net.members[0][0].out_features == 32  # authors: hidden 32
    with torch.no_grad():
        for m in bc.net.members:  # push the raw outputs far outside the bounds
            m[-1].bias.fill_(10.0)
    td = bc(TensorDict({keys.OBS: torch.randn(3, 4, 2)}, [3, 4]))
    assert td[keys.ACTION].shape == (3, 4, 2)
    assert torch.allclose(td[keys.ACTION][..., 0], torch.tensor(2.0))
    assert torch.allclose(td[keys.ACTION][..., 1], torch.tensor(1.0))
    # the action is the member mean (clamped), members scaled over the bounds
    bc2 = BCEnsemble(1, 1, num_members=3, action_low=-4.0, action_high=0.0)
    obs = torch.randn(6, 1)
    raw = bc2.member_outputs(obs)
    expected = (-2.0 + 2.0 * raw.mean(0)).clamp(-4.0, 0.0)
    assert torch.allclose(bc2.action(obs), expected)


def test_custom_keys():
    bc = BCEnsemble(2, 2, obs_key="pos", action_key=("agent", "act"))
    td = bc(TensorDict({"pos": torch.zeros(2, 2)}, [2]))
    assert td["agent", "act"].shape == (2, 2)
    with pytest.raises(KeyError, match="pos"):
        bc(TensorDict({keys.OBS: torch.zeros(2, 2)}, [2]))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"num_members": 0}, "num_members"),
        ({"num_cells": -1}, "num_cells"),
        ({"depth": 1.5}, "depth"),
        ({"action_low": 1.0, "action_high": 1.0}, "action_high"),
        ({"action_low": torch.zeros(3)}, "action_low"),
        ({"action_high": float("inf")}, "action_high"),
    ],
)
def test_refuses_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        BCEnsemble(2, 2, **kwargs)


def test_loss_falls_and_imitates():
    torch.manual_seed(0)
    demos = make_demos()
    bc = BCEnsemble(2, 2, action_low=-2.0, action_high=2.0)
    g = torch.Generator().manual_seed(0)
    metrics = train_bc(bc, demos, epochs=60, lr=1e-2, batch_size=30, generator=g)
    assert metrics["bc/num_samples"] == 60 and metrics["bc/num_updates"] == 120
    assert metrics["bc/loss"] < 0.05 * metrics["bc/loss_initial"]
    # it generalises to held-out states of the same expert
    test = make_demos(seed=1)
    err = (bc.action(test[keys.OBS]).detach() - test[keys.ACTION]).abs().mean()
    zero = test[keys.ACTION].abs().mean()
    assert float(err) < 0.25 * float(zero)
    assert not bc.training


def test_training_is_reproducible():
    demos = make_demos(k=2, t=10)
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        bc = BCEnsemble(2, 2, num_members=2, action_low=-2.0, action_high=2.0)
        train_bc(bc, demos, epochs=5, batch_size=8, generator=torch.Generator().manual_seed(1))
        outs.append(bc.action(demos[keys.OBS]))
    assert torch.equal(outs[0], outs[1])


def test_members_see_their_own_order():
    torch.manual_seed(0)
    bc = BCEnsemble(2, 2, num_members=2, action_low=-2.0, action_high=2.0)
    bc.net.members[1].load_state_dict(bc.net.members[0].state_dict())
    train_bc(bc, make_demos(k=2, t=10), epochs=2, batch_size=4, generator=torch.Generator().manual_seed(0))
    obs = torch.randn(5, 2)
    out = bc.member_outputs(obs)
    assert not torch.allclose(out[0], out[1])


def test_train_refuses_bad_input():
    bc = BCEnsemble(2, 2)
    with pytest.raises(KeyError, match="action"):
        train_bc(bc, TensorDict({keys.OBS: torch.zeros(3, 2)}, [3]))
    with pytest.raises(ValueError, match="observation"):
        train_bc(bc, TensorDict({keys.OBS: torch.zeros(3, 3), keys.ACTION: torch.zeros(3, 2)}, [3]))
    bad = make_demos(k=1, t=4)
    bad[keys.ACTION][0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        train_bc(bc, bad)
    with pytest.raises(ValueError, match="epochs"):
        train_bc(bc, make_demos(k=1, t=4), epochs=0)
    with pytest.raises(ValueError, match="lr"):
        train_bc(bc, make_demos(k=1, t=4), lr=0.0)
    with pytest.raises(ValueError, match="policy"):
        train_bc(torch.nn.Linear(2, 2), make_demos(k=1, t=4))
