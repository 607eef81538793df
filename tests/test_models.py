"""Tests of moprl.models: normaliser, dynamics, reward ensemble, RND bonus, random collection."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from moprl import keys
from moprl.models import DynamicsModel, DynamicsTrainer, Normalizer, RewardEnsemble, RNDBonus
from moprl.models.normalizer import check_finite_rows
from moprl.models.reward import stack_frames

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


def linear_transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 2, generator=g) * 0.6 - 0.3
    act = torch.rand(n, 2, generator=g) * 4 - 2
    nxt = obs + 0.06 * act + 0.02 * torch.sin(5 * obs)
    return TensorDict({keys.OBS: obs, keys.ACTION: act, keys.NEXT_OBS: nxt}, [n])


# ---------------------------------------------------------------- normaliser
class TestNormalizer:
    def test_round_trip_and_stats(self):
        x = (
            torch.randn(500, 3, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.1, 5.0, 100.0])
            + 7
        )
        norm = Normalizer(3)
        norm.fit(x)
        z = norm.normalize(x)
        torch.testing.assert_close(z.mean(0), torch.zeros(3), atol=1e-5, rtol=0)
        torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(3), atol=1e-4, rtol=0)
        torch.testing.assert_close(norm.denormalize(z), x, atol=1e-4, rtol=1e-5)

    def test_state_dict_carries_stats(self):
        norm = Normalizer(2)
        norm.fit(torch.tensor([[1.0, 2.0], [3.0, 6.0]]))
        other = Normalizer(2)
        other.load_state_dict(norm.state_dict())
        assert bool(other.fitted)
        torch.testing.assert_close(other.mean, torch.tensor([2.0, 4.0]))
        torch.testing.assert_close(other.std, torch.tensor([1.0, 2.0]))

    def test_constant_feature_min_std(self):
        norm = Normalizer(1, min_std=1e-3)
        norm.fit(torch.ones(10, 1))
        assert torch.isfinite(norm.normalize(torch.tensor([[2.0]]))).all()

    def test_constant_std_leaves_constant_features_unscaled(self):
        norm = Normalizer(2, constant_std=1.0)
        norm.fit(torch.tensor([[0.0, 3.0], [0.2, 3.0], [0.4, 3.0]]))
        torch.testing.assert_close(norm.std[1], torch.tensor(1.0))
        torch.testing.assert_close(norm.normalize(torch.tensor([[0.2, 8.0]])), torch.tensor([[0.0, 5.0]]))
        with pytest.raises(ValueError, match="constant_std"):
            Normalizer(2, constant_std=0.0)

    def test_refuses_nan(self):
        x = torch.zeros(5, 2)
        x[2, 1] = float("inf")
        x[4, 0] = float("nan")
        with pytest.raises(ValueError, match="2 of 5 rows"):
            Normalizer(2).fit(x)

    def test_check_finite_rows_names_keys(self):
        a, b = torch.zeros(4, 2), torch.zeros(4, 1)
        b[0] = float("nan")
        with pytest.raises(ValueError, match=r"1 of 4 rows.*'b'"):
            check_finite_rows(a=a, b=b)


# ------------------------------------------------------------------ dynamics
class TestDynamicsModel:
    def test_forward_shapes_any_batch(self):
        model = DynamicsModel(2, 3, num_cells=16, depth=2, ensemble_size=2)
        td = TensorDict({keys.OBS: torch.zeros(4, 5, 2), keys.ACTION: torch.zeros(4, 5, 3)}, [4, 5])
        out = model(td)
        assert out[keys.NEXT_OBS].shape == (4, 5, 2)
        assert out[keys.DYN_STD].shape == (4, 5, 2)
        assert model.in_keys == [keys.OBS, keys.ACTION]
        assert model.out_keys == [keys.NEXT_OBS, keys.DYN_STD]

    def test_predicts_delta_added_to_obs(self):
        model = DynamicsModel(2, 2, num_cells=8, depth=1)
        for p in model.net.parameters():
            nn.init.zeros_(p)
        obs = torch.randn(6, 2)
        nxt, std = model.predict(obs, torch.randn(6, 2))
        # zero network -> normalised delta 0 -> delta = target mean (0 before fitting)
        torch.testing.assert_close(nxt, obs)
        assert (std == 0).all()

    def test_shape_and_dtype_errors_name_the_key(self):
        model = DynamicsModel(2, 2, num_cells=8, depth=1)
        with pytest.raises(ValueError, match="'action'"):
            model.predict(torch.zeros(3, 2), torch.zeros(3, 5))
        with pytest.raises(TypeError, match="'observation'.*floating"):
            model.predict(torch.zeros(3, 2, dtype=torch.long), torch.zeros(3, 2))
        with pytest.raises(KeyError, match="'action'"):
            model(TensorDict({keys.OBS: torch.zeros(3, 2)}, [3]))

    def test_constructor_validation(self):
        with pytest.raises(ValueError, match="ensemble_size"):
            DynamicsModel(2, 2, ensemble_size=0)
        with pytest.raises(ValueError, match="propagation"):
            DynamicsModel(2, 2, propagation="median")
        with pytest.raises(ValueError, match="activation"):
            DynamicsModel(2, 2, activation=lambda: nn.ReLU())

    def test_ensemble_members_differ(self):
        torch.manual_seed(0)
        model = DynamicsModel(2, 2, num_cells=16, depth=2, ensemble_size=3)
        x = torch.randn(10, 4)
        out = model.net(x)
        assert not torch.allclose(out[0], out[1])
        assert not torch.allclose(out[1], out[2])
        _, std = model.predict(torch.randn(10, 2), torch.randn(10, 2))
        assert (std > 0).all()

    def test_random_propagation_uses_generator_and_picks_members(self):
        torch.manual_seed(0)
        model = DynamicsModel(2, 2, num_cells=16, depth=2, ensemble_size=4, propagation="random")
        obs, act = torch.randn(50, 2), torch.randn(50, 2)
        a, _ = model.predict(obs, act, generator=torch.Generator().manual_seed(3))
        b, _ = model.predict(obs, act, generator=torch.Generator().manual_seed(3))
        torch.testing.assert_close(a, b)
        members = obs + model.target_normalizer.denormalize(model.normalized_delta(obs, act))  # [E, 50, 2]
        # every row equals one of the members' predictions
        match = (members - a).abs().amax(-1) < 1e-6  # [E, 50]
        assert match.any(0).all()
        assert match.float().argmax(0).unique().numel() > 1

    def test_autocast_returns_obs_dtype(self):
        model = DynamicsModel(2, 2, num_cells=16, depth=2, ensemble_size=2)
        obs, act = torch.randn(7, 2), torch.randn(7, 2)
        ref, _ = model.predict(obs, act)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            nxt, std = model.predict(obs, act)
        assert nxt.dtype == torch.float32 and std.dtype == torch.float32
        torch.testing.assert_close(nxt, ref, atol=0.05, rtol=0.05)

    def test_save_load_with_normalizer(self, tmp_path):
        model = DynamicsModel(2, 2, num_cells=16, depth=2, ensemble_size=2, activation=nn.Tanh, std_key="s")
        data = linear_transitions(64)
        model.fit_normalizer(data[keys.OBS], data[keys.ACTION], data[keys.NEXT_OBS])
        path = tmp_path / "dyn.pt"
        model.save(path)
        assert not list(tmp_path.glob(".tmp-*"))
        loaded = DynamicsModel.load(path)
        assert loaded.std_key == "s" and loaded.out_key == keys.NEXT_OBS
        torch.testing.assert_close(loaded.input_normalizer.std, model.input_normalizer.std)
        obs, act = torch.randn(5, 2), torch.randn(5, 2)
        torch.testing.assert_close(loaded.predict(obs, act)[0], model.predict(obs, act)[0])
        with pytest.raises(ValueError, match="DynamicsModel"):
            RewardEnsemble.load(path)


class TestDynamicsTrainer:
    def test_loss_falls_and_beats_zero_delta(self):
        torch.manual_seed(0)
        model = DynamicsModel(2, 2, num_cells=32, depth=2)
        seen = []
        trainer = DynamicsTrainer(
            model,
            epochs=12,
            batch_size=32,
            generator=torch.Generator().manual_seed(0),
            progress=lambda e, m: seen.append(m["train/loss"]),
        )
        metrics = trainer.train(linear_transitions(400))
        assert len(seen) >= 5 and seen[-1] < 0.5 * seen[0]
        assert metrics["val/one_step_rmse"] < 0.3 * metrics["val/zero_delta_rmse"]
        assert set(metrics) >= {"train/loss", "val/loss", "val/one_step_rmse", "val/zero_delta_rmse"}

    def test_reads_replay_buffer_and_open_loop(self):
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
        rb.extend(linear_transitions(400))
        model = DynamicsModel(2, 2, num_cells=32, depth=2)
        trainer = DynamicsTrainer(model, epochs=10, batch_size=64, generator=torch.Generator().manual_seed(1))
        trainer.train(rb)
        # trajectories [N, T] generated by the same dynamics
        g = torch.Generator().manual_seed(2)
        n, t = 8, 6
        obs = torch.zeros(n, t, 2)
        act = torch.rand(n, t, 2, generator=g) * 2 - 1
        nxt = torch.zeros(n, t, 2)
        s = torch.rand(n, 2, generator=g) * 0.2 - 0.1
        for i in range(t):
            obs[:, i] = s
            s = s + 0.06 * act[:, i] + 0.02 * torch.sin(5 * s)
            nxt[:, i] = s
        traj = TensorDict({keys.OBS: obs, keys.ACTION: act, keys.NEXT_OBS: nxt}, [n, t])
        err = trainer.open_loop_rmse(traj, horizon=t)
        zero = float((obs[:, :1] - nxt).pow(2).mean().sqrt())
        assert math.isfinite(err) and err < zero
        with pytest.raises(ValueError, match="horizon"):
            trainer.open_loop_rmse(traj, horizon=t + 1)

    def test_restart_fits_from_fresh_weights_drawn_from_the_generator(self):
        data = linear_transitions(200)

        def fitted(restart, seed=3):
            torch.manual_seed(0)
            model = DynamicsModel(2, 2, num_cells=16, depth=2)
            trainer = DynamicsTrainer(model, epochs=2, batch_size=32, restart=restart,
                                      generator=torch.Generator().manual_seed(seed))
            trainer.train(data)
            first = {k: v.clone() for k, v in model.state_dict().items()}
            trainer.train(data)
            return first, model.state_dict(), trainer

        warm1, warm2, _ = fitted(False)
        fresh1, fresh2, trainer = fitted(True)
        again1, again2, _ = fitted(True)
        other1, _, _ = fitted(True, seed=4)
        w = "net.members.0.0.weight" if "net.members.0.0.weight" in warm1 else next(k for k in warm1 if "weight" in k)
        assert not torch.equal(fresh1[w], warm1[w])  # the first call already starts from drawn weights
        assert torch.equal(fresh1[w], again1[w]) and torch.equal(fresh2[w], again2[w])  # the generator fixes them
        assert not torch.equal(fresh1[w], other1[w])
        assert not torch.equal(fresh2[w], fresh1[w]) and not torch.equal(warm2[w], warm1[w])
        assert trainer.optimizer.state_dict()["state"]  # the fresh optimiser is the one that stepped
        state = torch.get_rng_state()
        trainer.train(data)
        assert torch.equal(torch.get_rng_state(), state)  # the host RNG is left alone

    def test_refuses_nan_rows_with_count(self):
        data = linear_transitions(50)
        data[keys.NEXT_OBS][[3, 7, 9]] = float("nan")
        data[keys.ACTION][3] = float("inf")
        trainer = DynamicsTrainer(DynamicsModel(2, 2, num_cells=8, depth=1), epochs=1)
        with pytest.raises(ValueError, match="3 of 50 rows"):
            trainer.train(data)

    def test_missing_key_and_bad_shape(self):
        trainer = DynamicsTrainer(DynamicsModel(2, 2, num_cells=8, depth=1), epochs=1)
        data = linear_transitions(20)
        with pytest.raises(KeyError, match="next"):
            trainer.train(data.exclude(keys.NEXT_OBS))
        bad = TensorDict(
            {
                keys.OBS: torch.zeros(20, 3),
                keys.ACTION: torch.zeros(20, 2),
                keys.NEXT_OBS: torch.zeros(20, 3),
            },
            [20],
        )
        with pytest.raises(ValueError, match="'observation'"):
            trainer.train(bad)

    def test_early_stopping_restores_best(self):
        torch.manual_seed(0)
        model = DynamicsModel(2, 2, num_cells=16, depth=1)
        # pure-noise targets: validation stops improving quickly
        data = linear_transitions(200)
        data[keys.NEXT_OBS] = data[keys.OBS] + torch.randn(200, 2, generator=torch.Generator().manual_seed(5))
        trainer = DynamicsTrainer(
            model, lr=1e-2, epochs=200, batch_size=16, patience=3, generator=torch.Generator().manual_seed(0)
        )
        metrics = trainer.train(data)
        assert metrics["train/epochs"] < 200
        assert metrics["train/epochs"] == metrics["train/best_epoch"] + 1 + 3


def rollouts(n: int, t: int, seed: int = 0, noise: float = 0.0) -> TensorDict:
    """``n`` whole trajectories of ``t`` steps of the linear dynamics, as flat rows (contiguous)."""
    g = torch.Generator().manual_seed(seed)
    obs, act, nxt = torch.zeros(n, t, 2), torch.rand(n, t, 2, generator=g) * 2 - 1, torch.zeros(n, t, 2)
    s = torch.rand(n, 2, generator=g) * 0.4 - 0.2
    for i in range(t):
        obs[:, i] = s
        s = s + 0.06 * act[:, i] + 0.02 * torch.sin(5 * s) + noise * torch.randn(n, 2, generator=g)
        nxt[:, i] = s
    return TensorDict({keys.OBS: obs, keys.ACTION: act, keys.NEXT_OBS: nxt}, [n, t]).reshape(-1)


class TestOpenLoopValidation:
    def test_whole_trajectories_stay_on_their_side_as_data_arrives(self):
        trainer = DynamicsTrainer(DynamicsModel(2, 2, num_cells=8, depth=1), val_fraction=0.25, val_horizon=5,
                                  generator=torch.Generator().manual_seed(0))
        small, big = rollouts(12, 10), rollouts(40, 10)
        big[: small.shape[0]] = small  # the same first 12 trajectories, 28 more after them
        val_a, train_a, windows = trainer._trajectory_split(small[keys.OBS], small[keys.NEXT_OBS])
        val_b, _, _ = trainer._trajectory_split(big[keys.OBS], big[keys.NEXT_OBS])
        traj = torch.arange(120) // 10
        assert set(val_a.tolist()) == {i for i in range(120) if int(traj[i]) in set(traj[val_a].tolist())}  # whole
        assert 0 < val_a.numel() < 120 and val_a.numel() + train_a.numel() == 120
        assert torch.equal(val_b[val_b < 120], val_a)  # an early trajectory keeps its side
        assert windows.shape[1] == 5 and bool((traj[windows] == traj[windows[:, :1]]).all())  # never across two
        assert windows.shape[0] == (val_a.numel() // 10) * 6  # every start that leaves 5 steps

    def test_a_refit_that_does_not_lower_the_error_keeps_the_weights(self):
        torch.manual_seed(0)
        model = DynamicsModel(2, 2, num_cells=32, depth=2)
        trainer = DynamicsTrainer(model, epochs=1, batch_size=32, val_horizon=8,
                                  generator=torch.Generator().manual_seed(0))
        data = rollouts(60, 10)
        first = trainer.train(data)  # one epoch: under-fit
        assert first["train/best_epoch"] == 0 and "val/open_loop_rmse" in first
        trainer.epochs = 30
        second = trainer.train(data)  # a refit that helps is taken
        assert second["train/best_epoch"] >= 0 and second["val/open_loop_rmse"] < 0.5 * first["val/open_loop_rmse"]
        before = {k: v.clone() for k, v in model.state_dict().items()}
        for group in trainer.optimizer.param_groups:
            group["lr"] = 5.0  # every step now wrecks the fit
        third = trainer.train(data)
        assert third["train/best_epoch"] == -1  # ... so the refit is refused
        for k, v in model.state_dict().items():
            assert torch.equal(v, before[k]), k  # the normaliser included
        assert third["val/open_loop_rmse"] == pytest.approx(second["val/open_loop_rmse"])

    def test_the_split_travels_with_the_trainer_state(self):
        make = lambda seed: DynamicsTrainer(DynamicsModel(2, 2, num_cells=8, depth=1), val_horizon=3,  # noqa: E731
                                            generator=torch.Generator().manual_seed(seed))
        a, b = make(0), make(1)
        data = rollouts(30, 6)
        split = lambda t: t._trajectory_split(data[keys.OBS], data[keys.NEXT_OBS])[0]  # noqa: E731
        assert not torch.equal(split(a), split(b))
        b.load_state_dict(a.state_dict())  # a resumed run validates on the trajectories it did before
        assert torch.equal(split(a), split(b))

    def test_bad_options(self):
        model = DynamicsModel(2, 2, num_cells=8, depth=1)
        with pytest.raises(ValueError, match="val_horizon"):
            DynamicsTrainer(model, val_horizon=0)
        with pytest.raises(ValueError, match="val_fraction > 0"):
            DynamicsTrainer(model, val_horizon=3, val_fraction=0.0)
        with pytest.raises(ValueError, match="no validation trajectory has 20 steps"):
            DynamicsTrainer(model, val_horizon=20, epochs=1).train(rollouts(10, 10))


# -------------------------------------------------------------------- reward
class TestRewardEnsemble:
    def test_shapes_and_keys(self):
        reward = RewardEnsemble(2, num_cells=16, depth=2)
        td = TensorDict({keys.OBS: torch.randn(4, 30, 2)}, [4, 30])
        reward(td)
        assert td[keys.REWARD_HAT].shape == (4, 30, 1)
        assert td[keys.REWARD_MEMBERS].shape == (4, 30, 3)
        torch.testing.assert_close(td[keys.REWARD_HAT].squeeze(-1), td[keys.REWARD_MEMBERS].mean(-1))
        assert reward.in_keys == [keys.OBS]

    def test_members_differ(self):
        torch.manual_seed(0)
        reward = RewardEnsemble(2, num_cells=16, depth=2, num_members=3)
        m = reward.members(torch.randn(20, 2))
        assert not torch.allclose(m[:, 0], m[:, 1]) and not torch.allclose(m[:, 1], m[:, 2])

    def test_state_action_input(self):
        reward = RewardEnsemble(2, action_dim=3, num_cells=8, depth=1)
        assert reward.members(torch.zeros(5, 2), torch.zeros(5, 3)).shape == (5, 3)
        with pytest.raises(ValueError, match="'action'"):
            reward.members(torch.zeros(5, 2))
        with pytest.raises(KeyError, match="'action'"):
            reward(TensorDict({keys.OBS: torch.zeros(5, 2)}, [5]))
        # the action changes the output
        a, b = (
            reward.members(torch.zeros(5, 2), torch.zeros(5, 3)),
            reward.members(torch.zeros(5, 2), torch.ones(5, 3)),
        )
        assert not torch.allclose(a, b)

    def test_state_only_ignores_action(self):
        reward = RewardEnsemble(2, num_cells=8, depth=1)
        td = TensorDict({keys.OBS: torch.zeros(5, 2), keys.ACTION: torch.ones(5, 9)}, [5])
        assert reward(td)[keys.REWARD_MEMBERS].shape == (5, 3)

    def test_frame_stack_padding_and_causality(self):
        x = torch.arange(6.0).reshape(1, 3, 2)  # T=3, F=2
        s = stack_frames(x, 3)
        assert s.shape == (1, 3, 6)
        torch.testing.assert_close(s[0, 0], torch.tensor([0.0, 1, 0, 1, 0, 1]))
        torch.testing.assert_close(s[0, 2], torch.tensor([0.0, 1, 2, 3, 4, 5]))
        reward = RewardEnsemble(2, num_cells=8, depth=1, frame_stack=2)
        obs = torch.randn(2, 10, 2)
        base = reward.members(obs)
        changed = obs.clone()
        changed[:, 5] += 1.0
        out = reward.members(changed)
        # steps before 5 unchanged; steps 5 and 6 see step 5; step 7+ unchanged
        torch.testing.assert_close(out[:, :5], base[:, :5])
        assert not torch.allclose(out[:, 5], base[:, 5]) and not torch.allclose(out[:, 6], base[:, 6])
        torch.testing.assert_close(out[:, 7:], base[:, 7:])
        with pytest.raises(ValueError):
            reward.members(torch.zeros(2))

    def test_trajectory_returns_items_and_pairs(self):
        reward = RewardEnsemble(2, num_cells=8, depth=1)
        items = TensorDict({keys.OBS: torch.randn(6, 30, 2)}, [6, 30])
        r = reward.trajectory_returns(items)
        assert r.shape == (6, 3)
        torch.testing.assert_close(r, reward.members(items[keys.OBS]).sum(1))
        pairs = TensorDict({keys.OBS: torch.randn(4, 2, 30, 2)}, [4, 2, 30])
        assert reward.trajectory_returns(pairs).shape == (4, 2, 3)

    def test_autocast(self):
        reward = RewardEnsemble(2, num_cells=16, depth=2)
        obs = torch.randn(8, 2)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            m = reward.members(obs)
        assert m.dtype == torch.float32
        torch.testing.assert_close(m, reward.members(obs), atol=0.05, rtol=0.05)

    def test_save_load(self, tmp_path):
        reward = RewardEnsemble(
            2, action_dim=1, num_members=2, num_cells=8, depth=1, frame_stack=2, members_key=("a", "b")
        )
        reward.save(tmp_path / "r.pt")
        loaded = RewardEnsemble.load(tmp_path / "r.pt")
        assert loaded.members_key == ("a", "b") and loaded.frame_stack == 2
        obs, act = torch.randn(3, 4, 2), torch.randn(3, 4, 1)
        torch.testing.assert_close(loaded.members(obs, act), reward.members(obs, act))

    def test_input_normalizer_is_applied_saved_and_checked(self, tmp_path):
        torch.manual_seed(0)
        reward = RewardEnsemble(2, action_dim=1, num_cells=8, depth=1)
        obs, act = torch.randn(50, 2) * 0.01 + 3.0, torch.rand(50, 1) * 2 - 1
        before = reward.members(obs, act)
        reward.fit_input_normalizer(obs, act)
        # the net now sees z-scores: the output equals the identity-normalised net on z-scored inputs
        z = reward.input_normalizer.normalize(torch.cat([obs, act], -1))
        identity = RewardEnsemble(2, action_dim=1, num_cells=8, depth=1)
        identity.net.load_state_dict(reward.net.state_dict())
        torch.testing.assert_close(reward.members(obs, act), identity.members(z[:, :2], z[:, 2:]))
        assert not torch.allclose(reward.members(obs, act), before)
        reward.save(tmp_path / "r.pt")
        torch.testing.assert_close(RewardEnsemble.load(tmp_path / "r.pt").members(obs, act), reward.members(obs, act))
        with pytest.raises(ValueError, match="'action'"):
            reward.fit_input_normalizer(obs)
        with pytest.raises(ValueError, match="batch shape"):
            reward.fit_input_normalizer(obs, act[:10])
        with pytest.raises(ValueError, match="NaN"):
            reward.fit_input_normalizer(obs, torch.full_like(act, float("nan")))

    def test_state_dict_without_input_normalizer_loads_as_identity(self):
        reward = RewardEnsemble(2, num_cells=8, depth=1)
        old = {k: v for k, v in reward.state_dict().items() if not k.startswith("input_normalizer.")}
        loaded = RewardEnsemble(2, num_cells=8, depth=1)
        loaded.input_normalizer.fit(torch.randn(10, 2) * 5)
        loaded.load_state_dict(old)  # an older checkpoint: strict load still succeeds
        assert not bool(loaded.input_normalizer.fitted)
        x = torch.randn(4, 2)
        torch.testing.assert_close(loaded.members(x), reward.members(x))


# ----------------------------------------------------------------------- RND
class TestRNDBonus:
    def test_higher_on_unseen_states(self):
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(0)
        rnd = RNDBonus(2, num_cells=64, out_dim=32, lr=1e-3)
        seen = torch.randn(512, 2, generator=g) * 0.05 + torch.tensor([-0.2, 0.0])
        losses = [rnd.update(seen, num_steps=10, batch_size=128, generator=g)["rnd/loss"] for _ in range(10)]
        assert losses[-1] < 0.5 * losses[0]  # the predictor's loss falls on the visited states
        rnd.eval()
        unseen = torch.randn(512, 2, generator=g) * 0.05 + torch.tensor([0.2, 0.2])
        b_seen, b_unseen = rnd.bonus(seen).mean(), rnd.bonus(unseen).mean()
        assert b_unseen > 2 * b_seen

    def test_eval_and_forward_do_not_change_statistics(self):
        rnd = RNDBonus(2, num_cells=16, out_dim=8)
        rnd.update(torch.randn(64, 2))
        before = {k: v.clone() for k, v in rnd.state_dict().items()}
        rnd.eval()
        td = TensorDict({keys.OBS: torch.randn(10, 3, 2) * 10}, [10, 3])
        assert rnd(td)[keys.RND_BONUS].shape == (10, 3, 1)
        rnd.train()
        rnd.bonus(torch.randn(10, 2) * 10)
        for k, v in rnd.state_dict().items():
            torch.testing.assert_close(v, before[k], msg=k)

    def test_update_changes_statistics_and_uses_torchrl_parts(self):
        from torchrl.envs.transforms import RNDTransform
        from torchrl.objectives import RNDLoss

        rnd = RNDBonus(2, num_cells=16, out_dim=8)
        assert isinstance(rnd.transform, RNDTransform) and isinstance(rnd.loss_module, RNDLoss)
        assert rnd.loss_module.obs_rms is rnd.obs_rms
        count = float(rnd.obs_rms.count)
        metrics = rnd.update(torch.randn(32, 2) + 3)
        assert float(rnd.obs_rms.count) > count
        assert rnd.obs_rms.mean.mean() > 1.0
        assert math.isfinite(metrics["rnd/loss"])

    def test_update_refuses_nan(self):
        rnd = RNDBonus(2, num_cells=16, out_dim=8)
        x = torch.zeros(8, 2)
        x[0, 0] = float("nan")
        with pytest.raises(ValueError, match="1 of 8 rows"):
            rnd.update(x)
        with pytest.raises(ValueError, match="'observation'"):
            rnd.bonus(torch.zeros(3, 5))

    def test_save_load(self, tmp_path):
        rnd = RNDBonus(2, num_cells=16, out_dim=8)
        rnd.update(torch.randn(64, 2), num_steps=3)
        rnd.save(tmp_path / "rnd.pt")
        loaded = RNDBonus.load(tmp_path / "rnd.pt").eval()
        x = torch.randn(5, 2)
        torch.testing.assert_close(loaded.bonus(x), rnd.eval().bonus(x))
        torch.testing.assert_close(loaded.reward_rms.var, rnd.reward_rms.var)


# ------------------------------------------------------------------ collect
class TestCollectRandom:
    def test_counts_and_order(self, tmp_path):
        from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

        from moprl.pretrain.exploration import collect_random

        buf, steps = collect_random(
            ContinuousActionVecMockEnv, num_trajectories=3, max_steps=4, storage_dir=str(tmp_path), seed=0
        )
        assert steps == 12 and len(buf) == 12
        data = buf[:]
        ids = data[keys.TRAJ_IDS].reshape(3, 4)
        assert (ids == ids[:, :1]).all() and ids[:, 0].unique().numel() == 3
        spec = ContinuousActionVecMockEnv().action_spec
        assert spec.is_in(data[keys.ACTION][0])
        buf2, _ = collect_random(ContinuousActionVecMockEnv, num_trajectories=3, max_steps=4, seed=0)
        torch.testing.assert_close(buf2[:][keys.ACTION], data[keys.ACTION])

    def test_the_actions_are_the_action_specs_uniform_draws_in_order(self):
        # the random policy draws from the leaf action spec (no composite tensordict a step): the same
        # numbers, in the same order, as the composite spec's draws under the same seed
        from torchrl.collectors import Collector
        from torchrl.envs.utils import RandomPolicy

        from moprl.envs import MazeEnv
        from moprl.pretrain.exploration import collect_random

        buf, steps = collect_random(lambda: MazeEnv(stepping="coarse", horizon=5), num_trajectories=3, seed=7)
        env = MazeEnv(stepping="coarse", horizon=5)
        env.set_seed(7)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(7)
            ref = Collector(env, RandomPolicy(env.full_action_spec), frames_per_batch=5, total_frames=steps)
            expected = torch.cat([b[keys.ACTION] for b in ref])
            ref.shutdown()
        assert steps == 15 and torch.equal(buf[:][keys.ACTION], expected)
        assert torch.equal(buf[:][keys.NEXT_OBS], torch.cat([expected[:0], buf[:][keys.NEXT_OBS]]))

    def test_action_repeat_holds_each_draw_and_restarts_with_every_trajectory(self):
        from moprl.envs import MazeEnv
        from moprl.pretrain.exploration import collect_random

        buf, steps = collect_random(lambda: MazeEnv(stepping="coarse", horizon=7), num_trajectories=4, seed=3,
                                    action_repeat=3)
        acts = buf[:][keys.ACTION].reshape(4, 7, 2)
        assert steps == 28
        for traj in acts:  # holds [0:3], [3:6], [6:7], each a new draw
            assert torch.equal(traj[0], traj[1]) and torch.equal(traj[0], traj[2])
            assert torch.equal(traj[3], traj[5]) and not torch.equal(traj[2], traj[3])
            assert not torch.equal(traj[5], traj[6])
        assert not torch.equal(acts[0, 6], acts[1, 0])  # a trajectory starts with a new draw
        again, _ = collect_random(lambda: MazeEnv(stepping="coarse", horizon=7), num_trajectories=4, seed=3,
                                  action_repeat=3)
        assert torch.equal(again[:][keys.ACTION], buf[:][keys.ACTION])
        one, _ = collect_random(lambda: MazeEnv(stepping="coarse", horizon=7), num_trajectories=4, seed=3)
        assert not torch.equal(one[:][keys.ACTION], buf[:][keys.ACTION])

    def test_held_actions_travel_further_in_the_maze(self):
        # what the option is for: the same budget of random steps reaches the goal's room more often
        from moprl.envs import MazeEnv
        from moprl.pretrain.exploration import collect_random

        share = {}
        for repeat in (1, 10):
            buf, _ = collect_random(lambda: MazeEnv(stepping="coarse"), num_trajectories=60, seed=0,
                                    action_repeat=repeat)
            share[repeat] = float((buf[:][keys.NEXT_OBS][:, 0] > 0.1).float().mean())
        assert share[10] > 1.5 * share[1], share

    def test_validation(self):
        from torchrl.data import Bounded

        from moprl.pretrain.exploration import HeldRandomPolicy, collect_random

        with pytest.raises(ValueError, match="num_trajectories"):
            collect_random(lambda: None, 0)
        for bad in (0, 1.5, True):
            with pytest.raises(ValueError, match="repeat"):
                HeldRandomPolicy(Bounded(-1.0, 1.0, shape=(2,)), repeat=bad)


def test_dynamics_with_a_constant_input_feature_stays_finite_on_new_values():
    """Exploration that never touched the itch leaves the force at 0 in every sample: a contact later
    must not be divided by a near-zero std (the predictions stay on the data's scale)."""
    from moprl.models import DynamicsModel

    g = torch.Generator().manual_seed(0)
    obs = torch.cat([torch.randn(200, 3, generator=g) * 0.05, torch.zeros(200, 1)], -1)
    act = torch.rand(200, 3, generator=g) * 2 - 1
    model = DynamicsModel(4, 3, num_cells=16, depth=1)
    model.fit_normalizer(obs, act, obs + 0.01 * torch.nn.functional.pad(act, (0, 1)))
    probe = obs[:5].clone()
    probe[:, 3] = 5.0  # a contact force never seen in the data
    nxt, _ = model.predict(probe, act[:5])
    assert torch.isfinite(nxt).all() and (nxt[:, :3] - probe[:, :3]).abs().max() < 1.0
