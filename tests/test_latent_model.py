"""The Maze-Image video model (LatentVideoModel), the latent model env and CEM planning in it.

The RSSM is checked on a toy moving-dot video against the copy-last-frame baseline (on the dot's
position read from the predicted frames, and on pixels); the env against TorchRL's spec checks and a
recurrent (LSTMModule) reward; the planner against random action sequences; recorded candidates
against their own decoded rollouts.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import LSTMModule

from moprl import keys
from moprl.envs.latent_model_env import LatentModelEnv
from moprl.models.latent import LatentVideoModel, decode_candidates
from moprl.planning import CEMPlanner

SMALL = dict(frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
SPEC = Bounded(-1.0, 1.0, shape=(2,))


def dot_video(n: int, t: int, size: int, gen: torch.Generator, speed: float = 2.0, sigma: float = 1.5):
    """A Gaussian dot moved by uniform actions in [-1, 1]^2 (``speed`` pixels per unit), stopped at the borders.

    Returns uint8 frames ``[n, t, 1, size, size]``, actions ``[n, t, 2]`` and the dot's ``(x, y)`` ``[n, t, 2]``.
    """
    pos = 3 + torch.rand(n, 2, generator=gen) * (size - 6)
    actions = torch.rand(n, t, 2, generator=gen) * 2 - 1
    path = []
    for i in range(t):
        path.append(pos)
        pos = (pos + speed * actions[:, i]).clamp(2, size - 3)
    path = torch.stack(path, 1)
    grid = torch.arange(size).float()
    yy, xx = torch.meshgrid(grid, grid, indexing="ij")
    d2 = (xx - path[..., 0, None, None]) ** 2 + (yy - path[..., 1, None, None]) ** 2
    frames = (255 * torch.exp(-d2 / (2 * sigma**2))).round().to(torch.uint8).unsqueeze(-3)
    return frames, actions, path


def dot_position(frames: torch.Tensor) -> torch.Tensor:
    """The intensity centroid ``(x, y)`` of each frame ``[..., 1, S, S]``: where the dot is, read from pixels."""
    f = frames.float().squeeze(-3)
    grid = torch.arange(f.shape[-1]).float()
    w = f / f.sum((-2, -1), keepdim=True).clamp_min(1e-6)
    return torch.stack([(w.sum(-2) * grid).sum(-1), (w.sum(-1) * grid).sum(-1)], -1)


def linear_reward(latent_dim: int, seed: int = 0) -> TensorDictModule:
    torch.manual_seed(seed)
    return TensorDictModule(torch.nn.Linear(latent_dim, 1), [keys.LATENT], [keys.REWARD])


def lstm_reward(latent_dim: int, seed: int = 0) -> tuple[LSTMModule, TensorDictSequential]:
    torch.manual_seed(seed)
    lstm = LSTMModule(input_size=latent_dim, hidden_size=6,
                      in_keys=[keys.LATENT, keys.REWARD_STATE_H, keys.REWARD_STATE_C],
                      out_keys=["embedding", keys.NEXT_REWARD_STATE_H, keys.NEXT_REWARD_STATE_C])
    head = TensorDictModule(torch.nn.Linear(6, 1), ["embedding"], [keys.REWARD])
    return lstm, TensorDictSequential(lstm, head)


def small_model(seed: int = 0) -> LatentVideoModel:
    torch.manual_seed(seed)
    return LatentVideoModel(2, **SMALL).eval()


class _Replay:
    """Writes precomputed actions ``[*B, T, A]`` one step at a time (a policy for env.rollout)."""

    def __init__(self, actions: torch.Tensor) -> None:
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td.set(keys.ACTION, self.actions[..., self.t, :])
        self.t += 1
        return td


# ---------------------------------------------------------------- the video model
def test_shapes_and_bad_input():
    model = small_model()
    frames = torch.zeros(2, 3, 4, 1, 16, 16, dtype=torch.uint8)
    assert model.observe(frames, torch.zeros(2, 3, 3, 2)).shape == (2, 3, 4, 12)
    assert model.predict(frames, torch.zeros(2, 3, 4, 2), context=2).shape == (2, 3, 2, 1, 16, 16)
    with pytest.raises(ValueError, match="uint8"):
        model.observe(frames.float(), torch.zeros(2, 3, 3, 2))
    with pytest.raises(ValueError, match="actions"):
        model.observe(frames, torch.zeros(2, 3, 2, 2))
    with pytest.raises(ValueError, match="frame_size"):
        LatentVideoModel(2, frame_size=20)


def test_fit_lowers_the_loss():
    frames, actions, _ = dot_video(16, 6, 16, torch.Generator().manual_seed(0))
    model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=16, state_dim=4, hidden_dim=16, kl_weight=0.1)
    seen = []
    history = model.fit(frames, actions, epochs=6, batch_size=8, lr=3e-3, generator=torch.Generator().manual_seed(1),
                        progress=lambda epoch, loss: seen.append((epoch, loss)))
    assert len(history) == 6 and all(map(lambda x: x == x, history))
    assert history[-1] < 0.6 * history[0], history
    assert seen == list(enumerate(history, 1))  # one report per epoch, from the one optimiser's run


def test_sampling_follows_the_generator():
    model = small_model()
    latent = torch.randn(3, 12)
    actions = torch.rand(3, 5, 2)
    a = model.imagine(latent, actions, generator=torch.Generator().manual_seed(4))
    b = model.imagine(latent, actions, generator=torch.Generator().manual_seed(4))
    c = model.imagine(latent, actions, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and not torch.equal(a, c)
    mean = model.imagine(latent, actions, sample=False)
    assert torch.equal(mean, model.imagine(latent, actions, sample=False))


@pytest.mark.slow
def test_rssm_beats_copy_last_frame_on_a_moving_dot():
    torch.manual_seed(0)
    frames, actions, _ = dot_video(64, 12, 16, torch.Generator().manual_seed(0))
    model = LatentVideoModel(2, frame_size=16, channels=8, belief_dim=32, state_dim=8, hidden_dim=32,
                             free_nats=1.0, kl_weight=0.1)
    model.fit(frames, actions, epochs=50, batch_size=8, lr=2e-3, generator=torch.Generator().manual_seed(1))
    test_frames, test_actions, path = dot_video(32, 12, 16, torch.Generator().manual_seed(5))
    pred = model.predict(test_frames, test_actions, context=2)  # 10 frames open loop
    truth, copy = test_frames[:, 2:], test_frames[:, 1:2].expand(-1, 10, -1, -1, -1)
    model_pos = (dot_position(pred) - path[:, 2:]).norm(dim=-1).mean(0)
    copy_pos = (path[:, 1:2] - path[:, 2:]).norm(dim=-1).mean(0)
    # the headline: where the dot is in the predicted frames, from 3 steps ahead on
    assert (model_pos[2:] < copy_pos[2:]).all(), (model_pos, copy_pos)
    assert model_pos[2:].mean() < 0.75 * copy_pos[2:].mean(), (model_pos, copy_pos)
    model_pix = (pred.float() - truth.float()).abs().mean()
    copy_pix = (copy.float() - truth.float()).abs().mean()
    assert model_pix < copy_pix, (model_pix, copy_pix)


def test_save_load_round_trip(tmp_path):
    model = small_model()
    model.fit(*dot_video(4, 4, 16, torch.Generator().manual_seed(0))[:2], epochs=1, batch_size=4,
              generator=torch.Generator().manual_seed(0))
    path = tmp_path / "video.pt"
    model.save(path)
    raw = torch.load(path, weights_only=True)
    assert raw["class"] == "LatentVideoModel" and raw["config"]["frame_size"] == 16
    loaded = LatentVideoModel.load(path)
    frames = torch.randint(0, 256, (2, 3, 1, 16, 16), dtype=torch.uint8)
    actions = torch.rand(2, 3, 2)
    torch.testing.assert_close(loaded.observe(frames, actions), model.observe(frames, actions))
    lat = model.observe(frames, actions)[:, -1]
    assert torch.equal(loaded.decode(loaded.imagine(lat, actions, sample=False)),
                       model.decode(model.imagine(lat, actions, sample=False)))
    torch.save({"class": "DynamicsModel", "config": {}, "state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a LatentVideoModel"):
        LatentVideoModel.load(tmp_path / "other.pt")


def test_foreground_weight_counts_the_pixels_that_differ_from_the_background(tmp_path):
    gen = torch.Generator().manual_seed(0)
    wall = torch.zeros(1, 16, 16, dtype=torch.uint8)
    wall[0, :, 7] = 115
    dots, actions, _ = dot_video(8, 5, 16, gen, sigma=0.6)
    frames = torch.maximum(dots, wall)  # a small moving dot in front of a static wall
    torch.manual_seed(0)
    weighted = LatentVideoModel(2, **SMALL, foreground_weight=20.0)
    with pytest.raises(RuntimeError, match="fit_background"):
        weighted.loss(frames, actions)
    background = weighted.fit_background(frames)
    assert torch.equal(background, wall.float() / 255 - 0.5)  # the dot is rare: the median is the wall
    plain = LatentVideoModel(2, **SMALL)
    plain.load_state_dict({k: v for k, v in weighted.state_dict().items() if k != "background"})
    assert "background" not in plain.state_dict()  # plain models' checkpoints are unchanged
    # frames that are all background: the same loss; frames with the dot: the dot's error counts more
    still = wall.expand(8, 5, 1, 16, 16).contiguous()
    loss = {name: {kind: float(m.loss(x, actions, generator=torch.Generator().manual_seed(1))["reconstruction"])
                   for kind, x in (("still", still), ("dot", frames))}
            for name, m in (("weighted", weighted), ("plain", plain))}
    assert loss["weighted"]["still"] == pytest.approx(loss["plain"]["still"], rel=1e-6)
    assert loss["weighted"]["dot"] > 1.03 * loss["plain"]["dot"], loss
    weighted.save(tmp_path / "w.pt")
    loaded = LatentVideoModel.load(tmp_path / "w.pt")
    assert loaded.config["foreground_weight"] == 20.0 and torch.equal(loaded.background, background)
    fresh = LatentVideoModel(2, **SMALL, foreground_weight=5.0)
    fresh.fit(frames, actions, epochs=1, batch_size=4, generator=torch.Generator().manual_seed(0))
    assert torch.equal(fresh.background, background)  # fit sets it on its first call
    with pytest.raises(ValueError, match="foreground_weight"):
        LatentVideoModel(2, **SMALL, foreground_weight=-1.0)


# ---------------------------------------------------------------- the latent model env
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_env_specs_and_any_batch(batch):
    model = small_model()
    env = LatentModelEnv(model, linear_reward(12), SPEC, generator=torch.Generator().manual_seed(0))
    check_env_specs(env)
    start = torch.randn(*batch, 12)
    td = env.reset(TensorDict({keys.LATENT: start}, batch_size=batch))
    torch.testing.assert_close(td[keys.LATENT], start)
    out = env.rollout(5, tensordict=td, auto_reset=False)  # random actions from the spec
    assert out[keys.NEXT_LATENT].shape == (*batch, 5, 12)
    assert out[keys.NEXT_REWARD].shape == (*batch, 5, 1)
    assert SPEC.is_in(out[keys.ACTION])
    assert not out[keys.NEXT_DONE].any()
    with pytest.raises(ValueError, match="must be shaped"):
        env.reset(TensorDict({keys.LATENT: torch.zeros(*batch, 5)}, batch_size=batch))


def test_env_steps_are_the_model_and_the_reward():
    model = small_model()
    reward = linear_reward(12)
    env = LatentModelEnv(model, reward, SPEC, sample=False)
    start, actions = torch.randn(3, 12), torch.rand(3, 4, 2) * 2 - 1
    out = env.rollout(4, _Replay(actions), tensordict=env.reset(TensorDict({keys.LATENT: start}, [3])),
                      auto_reset=False)
    latents = model.imagine(start, actions, sample=False)
    torch.testing.assert_close(out[keys.NEXT_LATENT], latents)
    torch.testing.assert_close(out[keys.NEXT_REWARD], reward.module(latents).detach())
    fast_latents, fast_reward, _ = env.imagine(start, actions)
    torch.testing.assert_close(fast_latents, latents)
    torch.testing.assert_close(fast_reward, out[keys.NEXT_REWARD].squeeze(-1).detach())


def test_lstm_reward_through_the_primer_and_the_fast_path():
    model = small_model()
    lstm, reward = lstm_reward(12)
    start, actions = torch.randn(3, 12), torch.rand(3, 5, 2) * 2 - 1
    bare = LatentModelEnv(model, reward, SPEC, sample=False)
    check_env_specs(bare)  # the env declares the LSTM's states itself (any batch)
    primed = TransformedEnv(LatentModelEnv(model, reward, SPEC, sample=False, batch_size=[3]),
                            lstm.make_tensordict_primer())
    check_env_specs(primed)
    rewards = []
    for env in (bare, primed):
        td = env.reset(TensorDict({keys.LATENT: start}, [3]))
        out = env.rollout(5, _Replay(actions), tensordict=td, auto_reset=False)
        # the LSTM's state is carried from step to step (the input of step 1 is the output of step 0)
        torch.testing.assert_close(out[keys.REWARD_STATE_H][:, 1], out[keys.NEXT, keys.REWARD_STATE_H][:, 0])
        assert out[keys.REWARD_STATE_H][:, 1].abs().sum() > 0
        rewards.append(out[keys.NEXT_REWARD].squeeze(-1).detach())
    _, fast, _ = bare.imagine(start, actions)
    torch.testing.assert_close(rewards[0], rewards[1])
    torch.testing.assert_close(fast, rewards[0])  # the whole-sequence (recurrent mode) scoring agrees


def test_rnd_bonus_adds_to_the_planning_reward():
    class Bonus(torch.nn.Module):
        def bonus(self, latent):
            return latent.pow(2).sum(-1)

    model = small_model()
    start, actions = torch.randn(2, 12), torch.rand(2, 3, 2)
    plain = LatentModelEnv(model, linear_reward(12), SPEC, sample=False)
    bonus = LatentModelEnv(model, linear_reward(12), SPEC, sample=False, rnd=Bonus(), rnd_weight=0.5)
    latents, r0, _ = plain.imagine(start, actions)
    _, r1, _ = bonus.imagine(start, actions)
    torch.testing.assert_close(r1 - r0, 0.5 * latents.pow(2).sum(-1))


# ---------------------------------------------------------------- planning in the latent env
def _random_returns(env: LatentModelEnv, start: torch.Tensor, n: int, horizon: int) -> torch.Tensor:
    actions = torch.rand(start.shape[0], n, horizon, 2, generator=torch.Generator().manual_seed(9)) * 2 - 1
    return env.imagine(start, actions)[1].sum(-1)  # [B, n]


@pytest.mark.parametrize("recurrent", [False, True])
def test_cem_beats_random_actions_in_the_latent_env(recurrent):
    model = small_model()
    reward = lstm_reward(12)[1] if recurrent else linear_reward(12)
    env = LatentModelEnv(model, reward, SPEC, sample=False)
    planner = CEMPlanner(env, 6, 4, 64, 8, generator=torch.Generator().manual_seed(0))
    start = torch.randn(4, 12, generator=torch.Generator().manual_seed(1))
    td = planner(TensorDict({keys.LATENT: start}, [4]))
    assert SPEC.is_in(td[keys.ACTION]) and td[keys.ACTION].shape == (4, 2)
    plan = planner.plan(TensorDict({keys.LATENT: start}, [4]))
    planned = env.imagine(start, plan)[1].sum(-1)
    random = _random_returns(env, start, 256, 6)
    # better than 95 % of 256 random action sequences from every start latent
    assert (planned > random.quantile(0.95, dim=1)).all(), (planned, random.quantile(0.95, dim=1))


def test_recorded_candidates_hold_latents_and_decode_to_frames():
    model = small_model()
    env = LatentModelEnv(model, linear_reward(12), SPEC, sample=False)
    planner = CEMPlanner(env, 5, 3, 32, 4, generator=torch.Generator().manual_seed(0))
    start = torch.randn(2, 12)
    planner.record_next_call(m_keep=2)
    planner(TensorDict({keys.LATENT: start}, [2]))
    cands = planner.pop_candidates()
    assert cands.batch_size == (2, 6)
    assert cands[keys.LATENT].shape == (2, 6, 5, 12)
    torch.testing.assert_close(cands[keys.START_OBS], start[:, None].expand(2, 6, 12))
    # each kept latent sequence is its own actions rolled out from the start latent
    torch.testing.assert_close(cands[keys.LATENT], model.imagine(cands[keys.START_OBS], cands[keys.ACTION],
                                                                  sample=False))
    before = model.frames_decoded
    decode_candidates(model, cands, start_frames_key="start_pixels")
    frames = cands[keys.PIXELS]
    assert frames.dtype == torch.uint8 and frames.shape == (2, 6, 5, 1, 16, 16)
    assert cands["start_pixels"].shape == (2, 6, 1, 16, 16)
    assert model.frames_decoded - before == 2 * 6 * 5 + 2 * 6  # the kept items only, never the population
    assert torch.equal(frames, model.decode(cands[keys.LATENT]))
    with pytest.raises(KeyError, match="no latents"):
        decode_candidates(model, cands.exclude(keys.LATENT))
