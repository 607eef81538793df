"""PlanningCollector: real transitions and candidates into TorchRL replay buffers."""

from __future__ import annotations

import functools
import pickle

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import SerialEnv

from moprl import keys
from moprl.collectors import CandidateRecorder, PlanningCollector
from moprl.envs import MazeEnv
from moprl.planning import CEMPlanner
from moprl.testing import make_toy_model_env

T = 5


def _planner(iters=3):
    return CEMPlanner(make_toy_model_env(), 4, iters, 24, 4, generator=torch.Generator().manual_seed(0))


def _collect(env, episodes, m_keep=2, iters=3, keep_steps=1):
    cands = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000))
    trans = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000))
    n_envs = max(1, env.batch_size.numel())
    col = PlanningCollector(
        env, _planner(iters), frames_per_batch=T * n_envs, total_frames=T * n_envs * episodes,
        candidates=cands, transitions=trans, m_keep=m_keep, episode_length=T,
        generator=torch.Generator().manual_seed(1), keep_steps=keep_steps,
    )
    batches = [b.clone() for b in col]
    col.shutdown()
    return col, batches, cands, trans


def test_single_env_one_recording_per_episode():
    env = MazeEnv(seed=0, stepping="coarse", horizon=T)
    col, batches, cands, trans = _collect(env, episodes=3)
    assert col.env_steps == 3 * T and len(trans) == 3 * T
    assert len(batches) == 3 and all(b.shape == (T,) for b in batches)
    assert all(env.action_spec.is_in(b[keys.ACTION]) for b in batches)
    items = cands[: len(cands)]
    assert len(items) == 3 * 3 * 2  # episodes x iterations x m_keep
    ep_ids = torch.stack([b[keys.TRAJ_IDS][0] for b in batches])
    assert set(items[keys.EPISODE_ID].tolist()) == set(ep_ids.tolist())
    for ep in ep_ids.tolist():
        sel = items[items[keys.EPISODE_ID] == ep]
        assert sel[keys.START_ID].unique().numel() == 1  # one planning call
        assert sel[keys.STEP_ID].unique().numel() == 1
        assert 0 <= int(sel[keys.STEP_ID][0]) < T
        assert sorted(sel[keys.CEM_ITER].tolist()) == [0, 0, 1, 1, 2, 2]
        assert sel[keys.IS_ELITE].tolist() == (sel[keys.CEM_ITER] == 2).tolist()
        # the candidates start where the real env was at t_keep
        batch = next(b for b in batches if int(b[keys.TRAJ_IDS][0]) == ep)
        step = int(sel[keys.STEP_ID][0])
        assert torch.allclose(sel[keys.START_OBS][0], batch[keys.OBS][step])
    assert items[keys.OBS].shape == (18, 4, 2)


def test_t_keep_varies_across_episodes():
    env = MazeEnv(seed=0, stepping="coarse", horizon=T)
    _, _, cands, _ = _collect(env, episodes=12, m_keep=1, iters=2)
    steps = cands[: len(cands)][keys.STEP_ID]
    assert steps.unique().numel() >= 3


def test_single_keep_step_draws_the_papers_t_keep_stream():
    # keep_steps=1 draws t_keep exactly as before the option existed: one randint per step and env
    env = MazeEnv(seed=0, stepping="coarse", horizon=T)
    _, _, cands, _ = _collect(env, episodes=4, m_keep=1, iters=2)
    items = cands[: len(cands)]
    gen = torch.Generator().manual_seed(1)
    draws = [int(torch.randint(0, T, (1,), generator=gen)) for _ in range(1 + 4 * T)]
    expected = [draws[1 + e * T] for e in range(4)]  # after the collector's dry run, each episode's first step
    got = [int(items[items[keys.EPISODE_ID] == e][keys.STEP_ID][0]) for e in items[keys.EPISODE_ID].unique().tolist()]
    assert got == expected


def test_several_keep_steps_record_distinct_steps_with_their_own_start():
    env = SerialEnv(2, functools.partial(MazeEnv, stepping="coarse", horizon=T))
    env.set_seed(0)
    _, batches, cands, _ = _collect(env, episodes=3, m_keep=2, iters=3, keep_steps=3)
    items = cands[: len(cands)]
    assert len(items) == 3 * 2 * 3 * 3 * 2  # episodes x envs x keep_steps x iterations x m_keep
    for ep in items[keys.EPISODE_ID].unique().tolist():
        sel = items[items[keys.EPISODE_ID] == ep]
        assert sel[keys.STEP_ID].unique().numel() == 3  # three distinct steps of the episode
        assert sel[keys.START_ID].unique().numel() == 3  # one start per recorded step
        for sid in sel[keys.START_ID].unique().tolist():
            one = sel[sel[keys.START_ID] == sid]
            assert one[keys.STEP_ID].unique().numel() == 1
            assert sorted(one[keys.CEM_ITER].tolist()) == [0, 0, 1, 1, 2, 2]
    # the draws differ across episodes (not the same three steps each time)
    sets = {tuple(sorted(items[items[keys.EPISODE_ID] == e][keys.STEP_ID].unique().tolist()))
            for e in items[keys.EPISODE_ID].unique().tolist()}
    assert len(sets) > 1
    with pytest.raises(ValueError, match="keep_steps"):
        CandidateRecorder(_planner(), m_keep=1, episode_length=T, keep_steps=T + 1)
    with pytest.raises(ValueError, match="keep_steps"):
        CandidateRecorder(_planner(), m_keep=1, episode_length=T, keep_steps=0)


def test_batched_env_records_for_each_env():
    env = SerialEnv(2, functools.partial(MazeEnv, stepping="coarse", horizon=T))
    env.set_seed(0)
    col, batches, cands, trans = _collect(env, episodes=2)
    assert col.env_steps == 2 * 2 * T and len(trans) == 2 * 2 * T
    items = cands[: len(cands)]
    assert len(items) == 2 * 2 * 3 * 2  # episodes x envs x iterations x m_keep
    assert items[keys.START_ID].unique().numel() == 4
    assert items[keys.EPISODE_ID].unique().numel() == 4


def test_dry_run_is_not_recorded_and_recorder_validates():
    env = MazeEnv(seed=0, stepping="coarse", horizon=T)
    cands = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    col = PlanningCollector(env, _planner(), frames_per_batch=T, total_frames=T, candidates=cands,
                            m_keep=2, episode_length=T)
    assert col.recorder.pop_pending() is None and col.env_steps == 0
    col.shutdown()
    for bad in (dict(m_keep=0), dict(episode_length=0)):
        kw = dict(m_keep=1, episode_length=1) | bad
        try:
            CandidateRecorder(_planner(), **kw)
        except ValueError as err:
            assert next(iter(bad)) in str(err)
        else:
            raise AssertionError("expected ValueError")


def test_planner_pickles_after_collector_registration():
    env = MazeEnv(seed=0, stepping="coarse", horizon=T)
    planner = _planner()
    cands = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    col = PlanningCollector(env, planner, frames_per_batch=T, total_frames=T, candidates=cands,
                            m_keep=1, episode_length=T)
    pickle.dumps(planner)
    col.shutdown()
