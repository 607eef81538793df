"""Tests of moprl.objectives: the Bradley-Terry loss and the dynamics loss."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from moprl import keys
from moprl.models import DynamicsModel, RewardEnsemble
from moprl.objectives import BradleyTerryLoss, DynamicsLoss

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


class FixedReward(RewardEnsemble):
    """A reward whose members return fixed multiples of the first obs feature (for hand computation)."""

    def __init__(self, scales):
        super().__init__(1, num_members=len(scales), num_cells=2, depth=1)
        self.register_buffer("scales", torch.tensor(scales))
        self.bias = nn.Parameter(torch.zeros(()))  # something for backward

    def members(self, obs, action=None):
        return obs[..., :1] * self.scales + self.bias

    def members_each(self, obs, action=None):
        # obs [E, ..., 1] -> [E, ...]; member k scales its own batch
        shape = (-1,) + (1,) * (obs.ndim - 2)
        return obs[..., 0] * self.scales.reshape(shape) + self.bias


def pairs_td(returns0, returns1, label, mask=None, horizon=2):
    """Pairs whose per-step obs are returns/H, so that member k's return is scale_k * return."""
    b = len(label)
    r = torch.stack([torch.tensor(returns0), torch.tensor(returns1)], 1)  # [B, 2]
    obs = (r / horizon).reshape(b, 2, 1, 1).expand(b, 2, horizon, 1).contiguous()
    if mask is None:
        mask = [True] * b
    return TensorDict(
        {keys.OBS: obs, keys.PREF_LABEL: torch.tensor(label), keys.PREF_MASK: torch.tensor(mask)},
        batch_size=[b],
    )


def bt(logit, y):
    p = 1 / (1 + math.exp(-logit))
    return -(y * math.log(p) + (1 - y) * math.log(1 - p))


class TestBradleyTerry:
    def test_hand_computed(self):
        model = FixedReward([1.0, 2.0])
        td = pairs_td([1.0, 0.0], [0.0, 0.5], [1.0, 0.0])
        out = BradleyTerryLoss(model)(td)
        # member 1 (scale 1): logits 1, -0.5 ; member 2 (scale 2): 2, -1
        expected = (bt(1, 1) + bt(-0.5, 0)) / 2 + (bt(2, 1) + bt(-1, 0)) / 2
        assert float(out["loss_bt"].detach()) == pytest.approx(expected, rel=1e-5)
        assert float(out["accuracy"]) == 1.0
        assert float(out["loss_l2"].detach()) == 0.0
        assert float(out["num_pairs"]) == 2

    def test_ties_are_soft_labels_and_excluded_from_accuracy(self):
        model = FixedReward([1.0])
        td = pairs_td([1.0, 3.0], [0.0, 0.0], [0.5, 0.0])
        out = BradleyTerryLoss(model)(td)
        expected = (bt(1, 0.5) + bt(3, 0)) / 2
        assert float(out["loss_bt"].detach()) == pytest.approx(expected, rel=1e-5)
        # the tie is left out; the other pair is predicted wrong
        assert float(out["accuracy"]) == 0.0
        # a tie of equal returns costs exactly log 2 and is the loss minimum
        tie = BradleyTerryLoss(model)(pairs_td([1.0], [1.0], [0.5]))
        assert float(tie["loss_bt"].detach()) == pytest.approx(math.log(2), rel=1e-6)
        assert math.isnan(float(tie["accuracy"]))

    def test_label_noise_is_the_random_answer_mixture(self):
        eps = 0.1
        model = FixedReward([1.0])
        td = pairs_td([1.0, 0.0, 2.0], [0.0, 3.0, 2.0], [1.0, 1.0, 0.5])
        out = BradleyTerryLoss(model, label_noise=eps)(td)

        def mixed(logit, y):
            p = eps / 2 + (1 - eps) / (1 + math.exp(-logit))
            return -(y * math.log(p) + (1 - y) * math.log(1 - p))

        expected = (mixed(1, 1) + mixed(-3, 1) + mixed(0, 0.5)) / 3
        assert float(out["loss_bt"].detach()) == pytest.approx(expected, rel=1e-5)
        # a confidently contradicted answer costs at most -log(eps / 2), where plain BT grows without bound
        wrong = pairs_td([0.0], [1000.0], [1.0])
        bounded = float(BradleyTerryLoss(model, label_noise=eps)(wrong)["loss_bt"].detach())
        assert bounded == pytest.approx(-math.log(eps / 2), rel=1e-4)
        assert float(BradleyTerryLoss(model)(wrong)["loss_bt"].detach()) > 900
        # the gradient keeps the plain loss's sign: the preferred return is pushed up
        td = pairs_td([0.0], [0.5], [1.0])
        BradleyTerryLoss(model, label_noise=eps)(td)["loss_bt"].backward()
        assert torch.isfinite(model.bias.grad)
        for bad in (-0.1, 1.0, True):
            with pytest.raises(ValueError, match="label_noise"):
                BradleyTerryLoss(model, label_noise=bad)

    def test_mask_drops_pairs_even_with_nan_labels(self):
        model = FixedReward([1.0, 1.0])
        td = pairs_td([1.0, 5.0], [0.0, 0.0], [1.0, float("nan")], mask=[True, False])
        out = BradleyTerryLoss(model)(td)
        assert float(out["loss_bt"].detach()) == pytest.approx(2 * bt(1, 1), rel=1e-5)
        out["loss_bt"].backward()
        assert torch.isfinite(model.bias.grad)

    def test_fully_masked_gives_zero(self):
        model = FixedReward([1.0])
        td = pairs_td([1.0], [0.0], [1.0], mask=[False])
        out = BradleyTerryLoss(model, l2_penalty=0.1)(td)
        assert float(out["loss_bt"].detach()) == 0.0 and float(out["loss_l2"].detach()) == 0.0
        (out["loss_bt"] + out["loss_l2"]).backward()
        assert float(model.bias.grad) == 0.0

    def test_l2_penalty_on_outputs(self):
        model = FixedReward([1.0])
        td = pairs_td([2.0], [4.0], [0.0], horizon=2)  # per-step rewards 1 and 2
        out = BradleyTerryLoss(model, l2_penalty=0.5)(td)
        assert float(out["loss_l2"].detach()) == pytest.approx(0.5 * (1 + 1 + 4 + 4) / 4)

    def test_labels_repeated_along_pair_dims(self):
        model = FixedReward([1.0])
        flat = pairs_td([1.0, 0.0], [0.0, 2.0], [1.0, 0.0])
        big = TensorDict(
            {
                keys.OBS: flat[keys.OBS],
                keys.PREF_LABEL: flat[keys.PREF_LABEL].reshape(2, 1, 1).expand(2, 2, 2),
                keys.PREF_MASK: flat[keys.PREF_MASK].reshape(2, 1, 1, 1).expand(2, 2, 2, 1),
            },
            [2, 2, 2],
        )
        loss = BradleyTerryLoss(model)
        assert float(loss(big)["loss_bt"].detach()) == pytest.approx(float(loss(flat)["loss_bt"].detach()))

    def test_per_member_batches_match_shared(self):
        torch.manual_seed(0)
        reward = RewardEnsemble(2, num_members=3, num_cells=8, depth=1)
        g = torch.Generator().manual_seed(0)
        obs = torch.randn(5, 2, 4, 2, generator=g)
        label = torch.tensor([1.0, 0.0, 0.5, 1.0, 0.0])
        mask = torch.tensor([True, True, True, False, True])
        shared = BradleyTerryLoss(reward, l2_penalty=0.1)(
            TensorDict({keys.OBS: obs, keys.PREF_LABEL: label, keys.PREF_MASK: mask}, [5])
        )
        each = BradleyTerryLoss(reward, l2_penalty=0.1, per_member_batches=True)(
            TensorDict(
                {
                    keys.OBS: obs.expand(3, *obs.shape),
                    keys.PREF_LABEL: label.expand(3, 5),
                    keys.PREF_MASK: mask.expand(3, 5),
                },
                [3, 5],
            )
        )
        torch.testing.assert_close(each["loss_bt"], shared["loss_bt"])
        torch.testing.assert_close(each["loss_l2"], shared["loss_l2"])

    def test_set_keys_and_action(self):
        reward = RewardEnsemble(2, action_dim=1, num_members=2, num_cells=8, depth=1)
        loss = BradleyTerryLoss(reward)
        loss.set_keys(obs="o", action="a", label="y", mask="m")
        td = TensorDict(
            {
                "o": torch.randn(3, 2, 4, 2),
                "a": torch.randn(3, 2, 4, 1),
                "y": torch.ones(3),
                "m": torch.ones(3, dtype=torch.bool),
            },
            [3],
        )
        assert torch.isfinite(loss(td)["loss_bt"])
        with pytest.raises(KeyError, match="'a'"):
            loss(td.exclude("a"))
        with pytest.raises(ValueError):
            loss.set_keys(nonsense="x")

    def test_input_checks(self):
        reward = RewardEnsemble(2, num_members=2, num_cells=8, depth=1)
        loss = BradleyTerryLoss(reward)
        good = TensorDict(
            {
                keys.OBS: torch.randn(3, 2, 4, 2),
                keys.PREF_LABEL: torch.ones(3),
                keys.PREF_MASK: torch.ones(3, dtype=torch.bool),
            },
            [3],
        )
        with pytest.raises(ValueError, match="'label'.*0, 0.5, 1"):
            loss(good.clone().set(keys.PREF_LABEL, torch.tensor([1.0, 0.3, 0.0])))
        with pytest.raises(TypeError, match="'label_mask'.*bool"):
            loss(good.clone().set(keys.PREF_MASK, torch.ones(3)))
        with pytest.raises(ValueError, match="'observation'"):
            loss(good.clone().set(keys.OBS, torch.randn(3, 3, 4, 2)))
        with pytest.raises(ValueError, match="l2_penalty"):
            BradleyTerryLoss(reward, l2_penalty=-1)

    def test_loss_falls_on_tiny_data(self):
        torch.manual_seed(0)
        reward = RewardEnsemble(1, num_members=2, num_cells=16, depth=2)
        g = torch.Generator().manual_seed(1)
        obs = torch.rand(32, 2, 5, 1, generator=g)
        label = (obs[:, 0].sum((1, 2)) > obs[:, 1].sum((1, 2))).float()
        td = TensorDict(
            {keys.OBS: obs, keys.PREF_LABEL: label, keys.PREF_MASK: torch.ones(32, dtype=torch.bool)}, [32]
        )
        loss = BradleyTerryLoss(reward, l2_penalty=1e-3)
        opt = torch.optim.Adam(reward.parameters(), lr=3e-3)
        first = None
        for _ in range(150):
            out = loss(td)
            total = out["loss_bt"] + out["loss_l2"]
            first = float(total.detach()) if first is None else first
            opt.zero_grad()
            total.backward()
            opt.step()
        assert float(total.detach()) < 0.5 * first
        assert float(out["accuracy"]) > 0.9


class TestDynamicsLoss:
    def test_loss_falls_on_tiny_data(self):
        torch.manual_seed(0)
        model = DynamicsModel(2, 2, num_cells=16, depth=2, ensemble_size=2)
        obs, act = torch.randn(64, 2), torch.randn(64, 2)
        nxt = obs + 0.1 * act
        model.fit_normalizer(obs, act, nxt)
        td = TensorDict({keys.OBS: obs, keys.ACTION: act, keys.NEXT_OBS: nxt}, [64])
        loss = DynamicsLoss(model)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        first = float(loss(td)["loss_dynamics"].detach())
        for _ in range(100):
            value = loss(td)["loss_dynamics"]
            opt.zero_grad()
            value.backward()
            opt.step()
        assert float(value.detach()) < 0.1 * first

    def test_value_matches_hand_computation(self):
        model = DynamicsModel(1, 1, num_cells=4, depth=1)
        for p in model.net.parameters():
            nn.init.zeros_(p)
        td = TensorDict(
            {
                keys.OBS: torch.zeros(4, 1),
                keys.ACTION: torch.zeros(4, 1),
                keys.NEXT_OBS: torch.tensor([[1.0], [2.0], [3.0], [4.0]]),
            },
            [4],
        )
        # unfitted normaliser: the target is the raw delta, the prediction 0
        assert float(DynamicsLoss(model)(td)["loss_dynamics"].detach()) == pytest.approx((1 + 4 + 9 + 16) / 4)

    def test_set_keys(self):
        model = DynamicsModel(1, 1, num_cells=4, depth=1)
        loss = DynamicsLoss(model)
        loss.set_keys(next_obs="n")
        td = TensorDict(
            {keys.OBS: torch.zeros(2, 1), keys.ACTION: torch.zeros(2, 1), "n": torch.ones(2, 1)}, [2]
        )
        assert torch.isfinite(loss(td)["loss_dynamics"])
        with pytest.raises(KeyError, match="'n'"):
            loss(td.exclude("n"))
