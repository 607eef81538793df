"""Tests of moprl.pretrain.demos: the scripted demonstrator, collection, save and load."""

from __future__ import annotations

import os

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.envs import MazeEnv
from moprl.envs.ground_truth import maze_reward, maze_success
from moprl.envs.maze import MazeWaypointController
from moprl.pretrain.demos import (
    DEMOS_FORMAT,
    ScriptedMazeDemonstrator,
    collect_demos,
    demo_trajectories,
    load_demos,
    save_demos,
)

#: tiny nets run faster without intra-op threads on the 2 shared cores
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def env():
    return MazeEnv(seed=0, stepping="coarse", horizon=6)


@pytest.fixture(scope="module")
def demos(env):
    return collect_demos(env, ScriptedMazeDemonstrator(), num_demos=2, seed=3)


def test_demonstrator_is_noisy_slow_controller():
    pos = torch.tensor([[-0.2, 0.1], [0.0, 0.0], [0.2, -0.2]])
    clean = ScriptedMazeDemonstrator(noise_std=0.0, gain=5.0).action(pos)
    ref = MazeWaypointController(gain=5.0).action(pos)
    assert torch.allclose(clean, ref)
    g = torch.Generator().manual_seed(0)
    noisy = ScriptedMazeDemonstrator(noise_std=1.0, generator=g).action(pos.expand(1000, 3, 2))
    assert noisy.abs().max() <= 2.0
    # the noise is centred on the controller (away from the clip) and has the std asked for
    assert torch.allclose(noisy.mean(0), ref, atol=0.15)
    assert 0.7 < float(noisy[:, 1].std(0).mean()) < 1.1
    # same generator seed, same actions
    again = ScriptedMazeDemonstrator(noise_std=1.0, generator=torch.Generator().manual_seed(0)).action(pos.expand(1000, 3, 2))
    assert torch.equal(noisy, again)


@pytest.mark.parametrize("kwargs", [{"noise_std": -1.0}, {"gain": 0.0}, {"f_max": -2.0}, {"generator": 3}])
def test_demonstrator_refuses_bad_arguments(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        ScriptedMazeDemonstrator(**kwargs)


def test_collect_layout_and_reproducible(env, demos):
    assert demos.batch_size == torch.Size([2, 6])
    assert demos[keys.OBS].shape == (2, 6, 2) and demos[keys.ACTION].shape == (2, 6, 2)
    # rollout layout: the next state of step t is the state of step t+1
    assert torch.equal(demos[keys.NEXT_OBS][:, :-1], demos[keys.OBS][:, 1:])
    assert bool(demos[keys.NEXT, keys.TRUNCATED][:, -1].all())
    again = collect_demos(env, ScriptedMazeDemonstrator(), num_demos=2, seed=3)
    assert torch.equal(again[keys.ACTION], demos[keys.ACTION])
    other = collect_demos(env, ScriptedMazeDemonstrator(), num_demos=2, seed=4)
    assert not torch.equal(other[keys.OBS][:, 0], demos[keys.OBS][:, 0])


def test_collect_from_given_starts_and_env_fn():
    starts = torch.tensor([[-0.2, 0.0], [-0.15, 0.2]])
    demos = collect_demos(lambda: MazeEnv(stepping="coarse", horizon=3), ScriptedMazeDemonstrator(), 2, seed=0,
                          start_obs=starts)
    assert torch.allclose(demos[keys.OBS][:, 0], starts)


def test_collect_refuses_bad_arguments(env):
    with pytest.raises(ValueError, match="num_demos"):
        collect_demos(env, ScriptedMazeDemonstrator(), 0, seed=0)
    with pytest.raises(ValueError, match="start_obs"):
        collect_demos(env, ScriptedMazeDemonstrator(), 2, seed=0, start_obs=torch.zeros(3, 2))


def test_demo_trajectories_uses_states_reached(demos):
    traj = demo_trajectories(demos)
    assert torch.equal(traj[keys.OBS], demos[keys.NEXT_OBS])
    assert torch.equal(traj[keys.ACTION], demos[keys.ACTION])


def test_save_load_round_trip(tmp_path, env, demos):
    path = tmp_path / "d" / "demos.pt"
    save_demos(demos, path)
    assert sorted(os.listdir(path.parent)) == ["demos.pt"]  # no temporary file left
    blob = torch.load(path, weights_only=True)
    assert blob["format"] == DEMOS_FORMAT
    loaded = load_demos(path, env)
    assert loaded.batch_size == demos.batch_size
    for key in (keys.OBS, keys.ACTION, keys.NEXT_OBS, keys.NEXT_REWARD):
        assert torch.equal(loaded[key], demos[key])
    # a bare TensorDict.to_dict() is accepted too
    torch.save(demos.to_dict(), tmp_path / "bare.pt")
    assert torch.equal(load_demos(tmp_path / "bare.pt", env)[keys.ACTION], demos[keys.ACTION])


def _broken(demos, what):
    td = demos.clone()
    if what == "obs_shape":
        td = TensorDict({keys.OBS: torch.zeros(2, 6, 3), keys.ACTION: td[keys.ACTION],
                         keys.NEXT_OBS: td[keys.NEXT_OBS]}, [2, 6])
    elif what == "action_shape":
        td = TensorDict({keys.OBS: td[keys.OBS], keys.ACTION: torch.zeros(2, 6, 1),
                         keys.NEXT_OBS: td[keys.NEXT_OBS]}, [2, 6])
    elif what == "action_dtype":
        td.set(keys.ACTION, td[keys.ACTION].double())
    elif what == "bounds":
        td[keys.ACTION][0, 2, 1] = 5.0
    elif what == "nan":
        td[keys.NEXT_OBS][1, 3, 0] = float("nan")
    elif what == "missing":
        td = td.exclude(keys.ACTION)
    return td


@pytest.mark.parametrize(
    "what, message",
    [
        ("obs_shape", r"'observation' must be shaped \[K, T, \*spec\] = \[2, 6, 2\], found \[2, 6, 3\]"),
        ("action_shape", r"'action' must be shaped \[K, T, \*spec\] = \[2, 6, 2\], found \[2, 6, 1\]"),
        ("action_dtype", r"'action' must have dtype torch.float32, found torch.float64"),
        ("bounds", r"'action' leaves the spec bounds \[-2, 2\] in 1 of 12 steps"),
        ("nan", r"\('next', 'observation'\) holds NaN or inf in 1 of 12 steps"),
        ("missing", r"no key 'action'"),
    ],
)
def test_load_refuses_bad_demos(tmp_path, env, demos, what, message):
    path = tmp_path / f"{what}.pt"
    save_demos(_broken(demos, what), path)
    with pytest.raises(ValueError, match=message):
        load_demos(path, env)


def test_load_refuses_bad_files(tmp_path, env, demos):
    with pytest.raises(ValueError, match="no demo file"):
        load_demos(tmp_path / "missing.pt", env)
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot read demo file"):
        load_demos(tmp_path / "junk.pt", env)
    torch.save({"format": "other/1", "data": {}}, tmp_path / "fmt.pt")
    with pytest.raises(ValueError, match="format 'other/1'"):
        load_demos(tmp_path / "fmt.pt", env)
    # a file that is not a plain dict of tensors does not load with weights_only=True
    torch.save({"data": object()}, tmp_path / "pickle.pt")
    with pytest.raises(ValueError, match="cannot read demo file"):
        load_demos(tmp_path / "pickle.pt", env)
    # a demo for another horizon is fine (T is free) but a 1-D batch is not
    torch.save({"format": DEMOS_FORMAT, "batch_size": [12], "data": demos.reshape(12).to_dict()}, tmp_path / "flat.pt")
    with pytest.raises(ValueError, match=r"batch \[K, T\]"):
        load_demos(tmp_path / "flat.pt", env)


@pytest.mark.slow
def test_demonstrator_is_suboptimal_but_competent():
    """Over 16 starts the demonstrator succeeds often but scores below the reference controller."""
    env = MazeEnv(seed=123, stepping="coarse")
    demos = collect_demos(env, ScriptedMazeDemonstrator(generator=torch.Generator().manual_seed(1)), 16, seed=123)
    ref = collect_demos(env, MazeWaypointController(), 16, seed=123)
    assert torch.equal(demos[keys.OBS][:, 0], ref[keys.OBS][:, 0])
    ret = maze_reward(demos[keys.NEXT_OBS]).sum(-1).mean()
    ref_ret = maze_reward(ref[keys.NEXT_OBS]).sum(-1).mean()
    success = maze_success(demos[keys.NEXT_OBS][:, -1]).float().mean()
    assert 0.5 <= float(success) < 1.0
    assert float(ret) < float(ref_ret) - 1.0
    assert float(ret) > -10.0
