"""Planning collection on many workers: multiprocess, torch.distributed (mp/gloo) and Ray backends."""

from __future__ import annotations

import functools
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Transform, TransformedEnv

from moprl import keys
from moprl.collectors import make_planning_collector, push_planner_weights
from moprl.envs import MazeEnv
from moprl.planning import CEMPlanner
from moprl.testing import make_toy_model_env
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
T = 4
ITERS = 2
M_KEEP = 2


def _planner(goal=(1.0, 0.0)):
    return CEMPlanner(make_toy_model_env(goal=goal), 3, ITERS, 16, 4, generator=torch.Generator().manual_seed(0))


def _buffers():
    return (TensorDictReplayBuffer(storage=LazyTensorStorage(10_000)),
            TensorDictReplayBuffer(storage=LazyTensorStorage(10_000)))


def _maze(horizon=T):
    return functools.partial(MazeEnv, stepping="coarse", horizon=horizon)


class _Slow(Transform):
    """Sleeps at every step, so that a batch takes long enough to be interrupted."""

    def __init__(self, delay: float) -> None:
        super().__init__()
        self.delay = delay

    def _call(self, next_tensordict):
        time.sleep(self.delay)
        return next_tensordict


def _slow_maze(seed=None, horizon=T, delay=0.05):
    return TransformedEnv(MazeEnv(seed=seed, stepping="coarse", horizon=horizon), _Slow(delay))


def _check_candidates(items, batches, num_workers):
    """Every planning call has one START_ID, one worker, one episode; ids never collide."""
    n_calls = sum(b.shape[0] for b in batches)  # one recorded call per worker episode
    assert len(items) == n_calls * ITERS * M_KEEP
    assert set(items[keys.WORKER_ID].tolist()) == set(range(num_workers))
    assert items[keys.START_ID].unique().numel() == n_calls
    assert items[keys.EPISODE_ID].unique().numel() == n_calls
    steps = torch.cat([b.reshape(-1) for b in batches])
    for sid in items[keys.START_ID].unique().tolist():
        sel = items[items[keys.START_ID] == sid]
        assert sel[keys.WORKER_ID].unique().numel() == 1 and sel[keys.EPISODE_ID].unique().numel() == 1
        assert sorted(sel[keys.CEM_ITER].tolist()) == sorted(list(range(ITERS)) * M_KEEP)
        # the candidates start where that worker's real env was at t_keep
        ep, step = int(sel[keys.EPISODE_ID][0]), int(sel[keys.STEP_ID][0])
        real = steps[steps[keys.EPISODE_ID] == ep]
        assert real[keys.WORKER_ID].unique().tolist() == [int(sel[keys.WORKER_ID][0])]
        assert torch.allclose(sel[keys.START_OBS][0], real[keys.OBS][step])
        assert torch.allclose(sel[keys.START_OBS], sel[keys.START_OBS][:1].expand_as(sel[keys.START_OBS]))


@pytest.fixture(scope="module")
def two_workers():
    """One 2-worker multiprocess collector for the tests below (starting workers costs seconds)."""
    cands, trans = _buffers()
    planner = _planner(goal=(1.0, 0.0))
    col = make_planning_collector("multiprocess", _maze(), planner, candidates=cands, transitions=trans,
                                  episode_length=T, m_keep=M_KEEP, num_workers=2, seed=3)
    yield col, iter(col), planner, cands, trans
    col.shutdown()


def test_multiprocess_two_workers_fill_one_candidate_and_one_transition_buffer(two_workers):
    col, it, _, cands, trans = two_workers
    n_trans, n_cands = len(trans), len(cands)
    batches = [next(it).clone() for _ in range(2)]
    assert all(b.shape == (2, T) for b in batches)
    assert len(trans) - n_trans == 2 * 2 * T  # exact env step count: 2 batches x 2 workers x T
    assert keys.CANDIDATES not in batches[0].keys() and keys.CANDIDATE_MASK not in batches[0].keys()
    for b in batches:  # row i of a batch is worker i's episode
        assert b[keys.WORKER_ID].tolist() == [[0] * T, [1] * T]
    _check_candidates(cands[n_cands: len(cands)], batches, num_workers=2)
    # the two workers plan with their own noise (same weights, same base seed, different worker ids)
    assert not torch.allclose(batches[0][keys.ACTION][0], batches[0][keys.ACTION][1])


def test_weight_sync_reaches_the_workers_with_its_version(two_workers):
    col, it, planner, cands, _ = two_workers
    reward = planner.env.world_model.reward
    version = col.recorder.policy_version

    def one_batch():
        n = len(cands)
        next(it)
        items = cands[n: len(cands)]
        return items[keys.MODEL_RETURN], items[keys.POLICY_VERSION]

    r0, v0 = one_batch()
    reward.goal.fill_(40.0)  # a far goal: model returns drop by ~40^2 per step
    col.recorder.policy_version += 1
    r1, v1 = one_batch()  # not pushed yet: the workers still plan with their old copy
    push_planner_weights(col)
    r2, v2 = one_batch()
    assert v0.unique().tolist() == [version] and v1.unique().tolist() == [version]
    assert v2.unique().tolist() == [version + 1]
    assert r0.min() > -100 and r1.min() > -100
    assert r2.max() < -1000


def test_a_killed_worker_is_named_and_leaves_both_buffers_whole():
    cands, trans = _buffers()
    col = make_planning_collector("multiprocess", functools.partial(_slow_maze, horizon=20), _planner(),
                                  candidates=cands, transitions=trans, episode_length=20, m_keep=M_KEEP,
                                  num_workers=2)
    try:
        it = iter(col)
        first = next(it).clone()
        before = (cands[: len(cands)].clone(), trans[: len(trans)].clone())
        victim = col.procs[1].pid
        timer = threading.Timer(0.4, os.kill, (victim, signal.SIGKILL))  # ~1 s into a 20 x 50 ms batch
        timer.start()
        with pytest.raises(RuntimeError, match="worker 1"):
            next(it)
        timer.join()
    finally:
        try:
            col.shutdown()
        except Exception:
            pass
    assert first.shape == (2, 20)
    # nothing of the interrupted batch reached the buffers: they hold exactly the first batch
    assert len(trans) == 2 * 20 and len(cands) == 2 * ITERS * M_KEEP
    after = (cands[: len(cands)], trans[: len(trans)])
    for old, new in zip(before, after, strict=True):
        assert (old.exclude("index") == new.exclude("index")).all()
    assert (after[0][keys.START_OBS].abs().sum(-1) > 0).all()  # no zero-filled (half-written) items


def _two_batches_with_a_weight_push(col, cands, trans) -> None:
    """Two batches of 2 workers around one weight push: whole buffers, both policy versions."""
    try:
        it = iter(col)
        batches = [next(it).clone()]
        col.recorder.policy_version += 1
        push_planner_weights(col)
        batches.append(next(it).clone())
    finally:
        col.shutdown()
    assert all(b.shape == (2, T) for b in batches) and len(trans) == 2 * 2 * T
    items = cands[: len(cands)]
    _check_candidates(items, batches, num_workers=2)
    assert items[keys.POLICY_VERSION].unique().tolist() == [0, 1]


@pytest.mark.slow
def test_distributed_backend_mp_gloo_collects_a_batch():
    cands, trans = _buffers()
    col = make_planning_collector("distributed", _maze(), _planner(), candidates=cands, transitions=trans,
                                  episode_length=T, m_keep=M_KEEP, num_workers=2, tcp_port=10_213)
    _two_batches_with_a_weight_push(col, cands, trans)


@pytest.fixture
def local_ray(monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: ray's socket paths have a length limit
    yield {"num_cpus": 2, "_temp_dir": tmp, "include_dashboard": False, "log_to_driver": False}
    ray.shutdown()
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow
def test_ray_backend_collects_a_batch(local_ray):
    cands, trans = _buffers()
    col = make_planning_collector("ray", _maze(), _planner(), candidates=cands, transitions=trans,
                                  episode_length=T, m_keep=M_KEEP, num_workers=2, ray_init_config=local_ray)
    _two_batches_with_a_weight_push(col, cands, trans)


def test_emitting_recorder_marks_every_keep_step_and_the_sink_gives_each_its_start():
    from tensordict import TensorDict

    from moprl.collectors.candidates import CandidateSink, EmittingCandidateRecorder

    rec = EmittingCandidateRecorder(_planner(), M_KEEP, T, torch.Generator().manual_seed(0), keep_steps=2)
    td = TensorDict({keys.OBS: torch.zeros(1, 2), keys.TRAJ_IDS: torch.zeros(1, dtype=torch.int64),
                     keys.WORKER_ID: torch.zeros(1, dtype=torch.int64)}, [1])
    rec(td.clone())  # the dry run
    steps = []
    for _ in range(2 * T):  # two episodes of one worker: trajectory ids 0 then 1
        td[keys.TRAJ_IDS] = torch.tensor([len(steps) // T])
        steps.append(rec(td.clone()))
    batch = torch.stack(steps, 1)  # [1 worker, 2T]
    assert batch[keys.CANDIDATE_MASK].reshape(2, T).sum(-1).tolist() == [2, 2]
    cands, _ = _buffers()
    CandidateSink(cands, None)(batch)
    items = cands[: len(cands)]
    assert len(items) == 2 * 2 * ITERS * M_KEEP
    assert items[keys.START_ID].unique().numel() == 4 and items[keys.EPISODE_ID].unique().numel() == 2


def test_factory_rejects_bad_arguments():
    cands, _ = _buffers()
    base = dict(candidates=cands, episode_length=T)
    for kwargs, name in (
        (dict(backend="mpi"), "backend"),
        (dict(backend="single", num_workers=2), "num_workers"),
        (dict(backend="multiprocess", num_workers=0), "num_workers"),
        (dict(backend="multiprocess", m_keep=0), "m_keep"),
        (dict(backend="multiprocess", keep_steps=T + 1), "keep_steps"),
        (dict(backend="multiprocess", frames_per_batch=0), "frames_per_batch"),
    ):
        backend = kwargs.pop("backend")
        with pytest.raises(ValueError, match=name):
            make_planning_collector(backend, _maze(), _planner(), **base, **kwargs)


def _cfg(run_dir, *extra):
    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        return compose("mop_rl", overrides=[f"run_dir={run_dir}", *extra])


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["collector.backend=mpi"], "collector.backend"),
        (["collector.num_workers=2"], "collector.num_workers"),
        (["collector=multiprocess", "collector.num_workers=0"], "collector.num_workers"),
        (["collector=multiprocess", "collector.sync=maybe"], "collector.sync"),
        (["collector=distributed", "collector.launcher=ssh"], "collector.launcher"),
        (["collector=ray", "collector.ray.worker_cpus=0"], "collector.ray.worker_cpus"),
    ],
)
def test_bad_collector_config_fails_up_front(tmp_path, overrides, message):
    with pytest.raises(F.ConfigError, match=message):
        F.validate_mop_rl(_cfg(tmp_path, *overrides))


def test_collector_settings_from_config(tmp_path):
    ray = F.make_collector_settings(_cfg(tmp_path, "collector=ray", "collector.ray.address=auto"))
    assert ray["backend"] == "ray" and ray["num_workers"] == 2
    assert ray["collector_options"]["ray_init_config"] == {"address": "auto"}
    local = F.make_collector_settings(_cfg(tmp_path, "collector=ray", "collector.num_workers=3"))
    assert local["collector_options"]["ray_init_config"] == {"num_cpus": 3}
    mp = F.make_collector_settings(_cfg(tmp_path, "collector=multiprocess", "collector.sync=false"))
    assert mp == {"backend": "multiprocess", "num_workers": 2, "sync": False, "collector_options": {}}


TINY = [
    "exploration.num_trajectories=12",
    "dynamics.num_cells=32", "dynamics.depth=2", "dynamics.epochs=3", "dynamics.batch_size=64",
    "reward.num_cells=32", "reward.depth=2", "reward.epochs=3",
    "planner.horizon=5", "planner.iterations=3", "planner.population=32", "planner.elites=4",
    "train.num_episodes=2", "train.queries_per_episode=2", "train.max_queries=4", "train.m_keep=3",
    "train.rnd_update_steps=5", "query.pool_size=10",
    "eval.every=2", "eval.num_rollouts=2",
    "domain.env.horizon=6", "logger=csv", "progress=false", "threads=1",
]


@pytest.mark.slow
def test_mop_rl_recipe_on_two_async_worker_processes(tmp_path):
    from moprl_recipes.mop_rl.main import run

    # sync=false: each training episode takes the first 2 worker episodes to finish (MultiAsyncCollector)
    res = run(_cfg(tmp_path, *TINY, "collector=multiprocess", "collector.sync=false"))
    assert res["episodes"] == 2 and res["num_queries"] == 4
    assert res["env_steps_training"] == 2 * 2 * 6  # 2 batches x 2 worker episodes x 6 steps, counted exactly
    last = res["history"][-1]
    assert last["budget/real_episodes"] == 4.0
    assert torch.get_num_threads() == 1


def test_sparse_candidates_travel_only_at_recorded_steps_and_dense_at_every_step():
    from tensordict import TensorDict

    from moprl.collectors.candidates import CandidateSink, EmittingCandidateRecorder

    td = TensorDict({keys.OBS: torch.zeros(1, 2), keys.TRAJ_IDS: torch.zeros(1, dtype=torch.int64),
                     keys.WORKER_ID: torch.zeros(1, dtype=torch.int64)}, [1])
    sparse = EmittingCandidateRecorder(_planner(), M_KEEP, T, torch.Generator().manual_seed(0), dry_run=False)
    batch = torch.stack([sparse(td.clone()) for _ in range(T)], 1)  # one episode, no dry run: every call is a step
    mask = batch[keys.CANDIDATE_MASK][0].tolist()
    objs = batch.get(keys.CANDIDATES).tolist()[0]
    assert sum(mask) == 1 and [o is not None for o in objs] == mask
    assert objs[mask.index(True)].batch_size == (ITERS * M_KEEP,)
    cands, _ = _buffers()
    CandidateSink(cands, None)(batch)
    assert len(cands) == ITERS * M_KEEP and cands[:][keys.STEP_ID].unique().tolist() == [mask.index(True)]

    dense = EmittingCandidateRecorder(_planner(), M_KEEP, T, torch.Generator().manual_seed(0), layout="dense")
    dense(td.clone())  # the dry run
    batch = torch.stack([dense(td.clone()) for _ in range(T)], 1)
    assert batch[keys.CANDIDATES].batch_size == (1, T, ITERS * M_KEEP)
    with pytest.raises(ValueError, match="dry run"):
        EmittingCandidateRecorder(_planner(), M_KEEP, T, layout="dense", dry_run=False)
