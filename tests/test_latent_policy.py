"""Acting from frames: the latent filter in the real Maze-Image env, and CEM planning from its latents."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import TransformedEnv

from moprl import keys
from moprl.collectors import PlanningCollector
from moprl.domains import make_domain
from moprl.envs.latent_model_env import LatentModelEnv
from moprl.models.latent import LatentVideoModel
from moprl.planning import CEMPlanner, FilteredPlanner, LatentFilter

S = 16  # the frame side of every test here


def _model(seed: int = 0, **kw) -> LatentVideoModel:
    torch.manual_seed(seed)
    cfg = {"channels": 4, "belief_dim": 8, "state_dim": 4, "hidden_dim": 8, **kw}
    return LatentVideoModel(2, frame_size=S, **cfg).eval()


def _maze(horizon: int = 5):
    return make_domain("maze_image", stepping="coarse", image_size=S, horizon=horizon)


def _env(filt: LatentFilter, horizon: int = 5, seed: int = 0) -> TransformedEnv:
    return TransformedEnv(_maze(horizon).make_env(seed=seed), filt.make_env_transforms())


def _random_policy(env, filt, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    high = env.action_spec.space.high

    def policy(td):
        filt(td)
        td.set(keys.ACTION, (torch.rand(2, generator=gen) * 2 - 1) * high)
        return td

    return policy


def _episodes(td, horizon: int):
    """``[E, T, ...]`` views of a rollout of whole episodes of ``horizon`` steps."""
    return td.reshape(-1, horizon)


# ------------------------------------------------------------------------------------------------ (a), (b)
def test_step_by_step_filtering_equals_batch_filtering_over_episodes():
    model = _model()
    filt = LatentFilter(model)
    env = _env(filt, horizon=5)
    td = env.rollout(15, _random_policy(env, filt), break_when_any_done=False)  # 3 episodes, auto-reset
    assert td[keys.IS_INIT].squeeze(-1).tolist() == [True, False, False, False, False] * 3
    ep = _episodes(td, 5)
    batch = model.observe(ep[keys.OBS], ep[keys.ACTION])  # [3, 5, D]: each episode at once
    assert torch.allclose(ep[keys.LATENT], batch, atol=1e-5), (ep[keys.LATENT] - batch).abs().max()
    # the carried state is this step's posterior, and the next step's root holds it
    assert torch.equal(td[keys.NEXT_FILTER_LATENT], td[keys.LATENT])
    assert torch.equal(ep[keys.FILTER_LATENT][:, 1:], ep[keys.LATENT][:, :-1])
    assert not ep[keys.FILTER_LATENT][:, 0].any()  # zeroed at each reset
    # the filter really carries the past: a frame filtered alone gets another latent
    alone = model.observe(ep[keys.OBS][:, 1:2])[:, 0]
    assert not torch.allclose(ep[keys.LATENT][:, 1], alone, atol=1e-3)


def test_is_init_restarts_the_filter_and_mixed_batches_filter_each_row_on_its_own():
    model = _model(1)
    filt = LatentFilter(model)
    gen = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (4, 3, 1, S, S), dtype=torch.uint8, generator=gen)
    actions = torch.rand(4, 3, 2, generator=gen) - 0.5
    full = model.observe(frames, actions)
    # at step 2, rows 0 and 2 start a new episode (is_init), rows 1 and 3 go on
    td = TensorDict({keys.OBS: frames[:, 2], keys.ACTION: actions[:, 1], keys.FILTER_LATENT: full[:, 1],
                     keys.IS_INIT: torch.tensor([[True], [False], [True], [False]])}, [4])
    out = filt(td)[keys.LATENT]
    fresh = model.observe(frames[:, 2:3])[:, 0]
    assert torch.allclose(out[[0, 2]], fresh[[0, 2]], atol=1e-5)
    assert torch.allclose(out[[1, 3]], full[[1, 3], 2], atol=1e-5)
    assert not torch.allclose(fresh[[1, 3]], full[[1, 3], 2], atol=1e-3)  # so the two cases are told apart


def test_the_filter_refuses_inputs_it_cannot_filter():
    filt = LatentFilter(_model())
    frame = torch.zeros(1, S, S, dtype=torch.uint8)
    with pytest.raises(KeyError, match="InitTracker"):
        filt(TensorDict({keys.OBS: frame, keys.FILTER_LATENT: torch.zeros(12)}, []))
    with pytest.raises(KeyError, match=r"previous \['action'\]"):
        filt(TensorDict({keys.OBS: frame, keys.FILTER_LATENT: torch.zeros(12), keys.IS_INIT: torch.zeros(1, dtype=torch.bool)}, []))
    with pytest.raises(ValueError, match=r"uint8 frames \[\*B, 1, 16, 16\]"):
        filt(TensorDict({keys.OBS: torch.zeros(1, 32, 32, dtype=torch.uint8)}, []))
    with pytest.raises(ValueError, match="uint8"):
        filt(TensorDict({keys.OBS: torch.zeros(1, S, S)}, []))
    with pytest.raises(ValueError, match="must differ"):
        LatentFilter(_model(), state_key=keys.LATENT)


def test_a_sampling_filter_draws_from_its_generator():
    model = _model()
    frames = torch.randint(0, 256, (2, 1, S, S), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    draw = [LatentFilter(model, sample=True, generator=torch.Generator().manual_seed(s))(
        TensorDict({keys.OBS: frames}, [2]))[keys.LATENT] for s in (0, 0, 1)]
    assert torch.equal(draw[0], draw[1]) and not torch.equal(draw[0], draw[2])
    mean = LatentFilter(model)(TensorDict({keys.OBS: frames}, [2]))[keys.LATENT]
    assert torch.equal(draw[0][:, :8], mean[:, :8])  # the belief is deterministic, only the state is sampled


# ------------------------------------------------------------------------------------------------ (c)
def _planner(model, horizon=4, seed=0, reward=None) -> CEMPlanner:
    reward = reward or TensorDictModule(torch.nn.Linear(model.latent_dim, 1), [keys.LATENT], [keys.REWARD])
    spec = _maze().make_env(seed=0).action_spec
    latent_env = LatentModelEnv(model, reward, spec, sample=False)
    return CEMPlanner(latent_env, horizon, 2, 16, 4, generator=torch.Generator().manual_seed(seed))


def test_torchrl_collector_runs_filter_and_planner_in_the_real_image_maze():
    model = _model()
    filt = LatentFilter(model)
    planner = _planner(model)
    policy = TensorDictSequential(filt, planner)
    col = Collector(lambda: _env(filt, horizon=5), policy, frames_per_batch=10, total_frames=10,
                    auto_register_policy_transforms=False)
    batch = next(iter(col))
    col.shutdown()
    assert batch.batch_size == (10,)
    frames, action, latent = batch[keys.OBS], batch[keys.ACTION], batch[keys.LATENT]
    assert frames.dtype == torch.uint8 and frames.shape == (10, 1, S, S)
    assert latent.shape == (10, model.latent_dim) and torch.isfinite(latent).all()
    assert planner.action_spec.is_in(action) and action.abs().max() <= 0.6 + 1e-6
    assert action.std(0).min() > 0  # the planner acted (a linear reward pushes, not a constant)
    # the collector's steps filtered as the batch would: episodes of 5 from the collected frames and actions
    ep = batch.reshape(2, 5)
    assert ep[keys.IS_INIT][:, 0].all()
    assert torch.allclose(ep[keys.LATENT], model.observe(ep[keys.OBS], ep[keys.ACTION]), atol=1e-5)


def test_planning_collector_records_decoded_candidates_from_filtered_latents():
    model = _model()
    filt = LatentFilter(model)
    policy = FilteredPlanner(filt, _planner(model, horizon=3), frames_key=keys.PIXELS)
    cands = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    col = PlanningCollector(lambda: _env(filt, horizon=4), policy, frames_per_batch=8, total_frames=8,
                            candidates=cands, m_keep=2, episode_length=4, generator=torch.Generator().manual_seed(0))
    batches = list(col)
    col.shutdown()
    assert len(batches) == 1 and len(cands) == 2 * 2 * 2  # 2 episodes x 2 iterations x m_keep
    items = cands[:]
    assert items[keys.LATENT].shape == (8, 3, model.latent_dim)
    assert items[keys.PIXELS].shape == (8, 3, 1, S, S) and items[keys.PIXELS].dtype == torch.uint8
    # each candidate starts at the latent filtered at its step of its episode
    ep = batches[0].reshape(2, 4)
    for item in items:
        row = int((ep[keys.EPISODE_ID][:, 0] == item[keys.EPISODE_ID]).nonzero())
        assert torch.allclose(ep[keys.LATENT][row, int(item[keys.STEP_ID])], item[keys.START_OBS])


def test_filtered_planner_refuses_a_planner_that_starts_elsewhere():
    model = _model()
    with pytest.raises(ValueError, match="starts from 'latent' but the filter writes 'observation'"):
        FilteredPlanner(LatentFilter(model, latent_key=keys.OBS, obs_key="frames"), _planner(model))
