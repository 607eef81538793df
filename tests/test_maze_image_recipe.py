"""MoP-RL on Maze-Image through the recipe (``domain=maze_image dynamics=latent_video reward=sequence``), tiny.

16 x 16 frames, a small video model and a few episodes: the whole path runs (exploration of frames, the
video model's world, planning from filtered latents, queries shown as decoded frames, the image labeler on
them, the sequence reward refitted on their latents), a second user reuses the world, a resumed run goes
on, and the wrong groups are refused up front.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from moprl import keys
from moprl.preferences.dataset import PreferenceDataset
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")

IMAGE = ["domain=maze_image"]  # the domain picks its world (dynamics=latent_video) and reward (reward=sequence)
TINY = [
    "domain.env.image_size=16", "domain.env.horizon=6",
    "exploration.num_trajectories=8",
    "dynamics.channels=4", "dynamics.belief_dim=16", "dynamics.state_dim=4", "dynamics.hidden_dim=16",
    "dynamics.epochs=2", "dynamics.batch_size=4",
    "reward.num_members=2", "reward.hidden_size=8", "reward.num_cells=8", "reward.epochs=3",
    "planner.horizon=4", "planner.iterations=3", "planner.population=16", "planner.elites=4",
    "train.num_episodes=2", "train.queries_per_episode=2", "train.max_queries=4", "train.m_keep=3",
    "train.rnd_update_steps=3", "query.pool_size=6",
    "eval.every=2", "eval.num_rollouts=2",
    "logger=csv", "progress=false", "threads=1",
]


def _cfg(run_dir, *extra, image=IMAGE, tiny=TINY):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[*image, *tiny, f"run_dir={run_dir}", f"worlds_dir={run_dir.parent}/worlds",
                                            *extra])


def _run(cfg):
    from moprl_recipes.mop_rl.main import run

    return run(cfg)


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("maze_image") / "userA"
    return run_dir, _run(_cfg(run_dir))


def test_a_tiny_image_run_plans_from_frames_and_asks_about_predicted_frames(first):
    run_dir, res = first
    assert res["episodes"] == 2 and res["num_queries"] == 4
    assert 0.0 <= res["eval/success_rate"] <= 1.0
    assert res["env_steps_exploration"] == 8 * 6 and res["env_steps_training"] == 2 * 6
    world = json.loads((Path(res["world"]) / "world.json").read_text())
    assert world["dynamics_class"] == "LatentVideoModel"
    pairs = PreferenceDataset(run_dir / "preferences").as_tensordict()
    assert len(pairs) == 4
    # what the labeler judged: decoded uint8 frames; what the reward learnt from: the latents beside them
    assert pairs[keys.OBS].dtype == torch.uint8 and pairs[keys.OBS].shape[-4:] == (4, 1, 16, 16)
    assert pairs[keys.LATENT].shape[-2:] == (4, 16 + 4)
    assert pairs[keys.PREF_MASK].any()
    for png in ("learning_curve.png",):
        assert (run_dir / png).stat().st_size > 1000
    # the frames decoded per episode are the kept candidates' only: t_keep's 3 iterations x m_keep 3 x horizon 4
    (log,) = run_dir.glob("logs/*/scalars/video/frames_decoded.csv")  # torchrl's CSVLogger: step,value rows
    assert [float(line.split(",")[1]) for line in log.read_text().split()] == [3 * 3 * 4] * 2


def test_a_second_user_reuses_the_image_world_and_explores_nothing(first, tmp_path):
    run_dir, res = first
    again = _run(_cfg(tmp_path / "userB", f"world={res['world']}", "train.num_episodes=1"))
    assert again["env_steps_exploration"] == 0 and again["world"] == res["world"]
    assert again["world_given"] is True


def _state(run_dir):
    from moprl.algorithms.checkpoint import CheckpointDir

    return CheckpointDir(run_dir / "checkpoints").load_latest()[0]


def _assert_same_learning(a_dir, b_dir) -> None:
    """The two runs' learnt reward, video model and RND, and their labelled pairs, are bit for bit equal."""
    a, b = _state(a_dir), _state(b_dir)
    for part in ("reward_model", "dynamics", "rnd"):
        for name, tensor in a[part].items():
            assert torch.equal(tensor, b[part][name]), f"{part}.{name} differs"
    la, lb = (PreferenceDataset(d / "preferences").as_tensordict() for d in (a_dir, b_dir))
    assert torch.equal(la[keys.PREF_LABEL], lb[keys.PREF_LABEL]) and torch.equal(la[keys.OBS], lb[keys.OBS])


def test_a_run_stopped_after_one_episode_and_resumed_equals_the_uninterrupted_run(first, tmp_path):
    run_dir, res = first
    part = tmp_path / "resumed"
    _run(_cfg(part, "train.num_episodes=1"))
    resumed = _run(_cfg(part))  # the same command with the full budget: resumes from episode 1
    assert resumed["episodes"] == 2 and resumed["env_steps_training"] == res["env_steps_training"]
    _assert_same_learning(run_dir, part)
    assert resumed["eval/success_rate"] == res["eval/success_rate"]


@pytest.mark.parametrize("image, extra, message", [
    (["domain=maze_image", "dynamics=mlp"], [], "observes frames: pass dynamics=latent_video reward=sequence"),
    (["domain=maze_image", "reward=ensemble"], [], "pass reward=sequence"),
    (["dynamics=latent_video", "reward=sequence"], [], "needs a domain that observes frames"),
    (IMAGE, ["dynamics.frame_size=32", *TINY], "dynamics.frame_size=32 but the env renders 16 x 16"),
    (IMAGE, ["exploration=rnd_sac", *TINY], "exploration.method other than random"),
])
def test_a_frame_run_with_the_wrong_parts_is_refused_up_front(tmp_path, image, extra, message):
    cfg = _cfg(tmp_path / "run", *extra, image=image, tiny=[])
    with pytest.raises(F.ConfigError, match=message):
        _run(cfg)
    assert not (tmp_path / "run").exists()


class _ZeroRewardMaze:
    """A maze env whose hidden reward is always 0 (made lazily, so that importing this test costs nothing)."""

    def __new__(cls, *args, **kwargs):
        from moprl.envs import MazeEnv

        class Zero(MazeEnv):
            def _step(self, tensordict):
                out = super()._step(tensordict)
                out.set(keys.REWARD, torch.zeros_like(out.get(keys.REWARD)))
                return out

        return Zero(*args, **kwargs)


def test_the_env_reward_does_not_leak_into_the_image_path(first, tmp_path, monkeypatch):
    from moprl.domains import DOMAINS

    run_dir, _ = first
    monkeypatch.setattr(DOMAINS["maze_image"], "env_cls", _ZeroRewardMaze)
    zero = tmp_path / "zero"
    _run(_cfg(zero))
    _assert_same_learning(run_dir, zero)


def test_image_demos_pretrain_the_sequence_reward_on_latents_and_store_decoded_frames(tmp_path):
    run_dir = tmp_path / "demos"
    res = _run(_cfg(run_dir, "demos=scripted", "demos.num=2", "demos.gain=10", "demos.noise_std=0.05",
                    "demos.rollouts_per_level=2", "train.num_episodes=1"))
    assert res["episodes"] == 1
    drex = PreferenceDataset(run_dir / "preferences").as_tensordict(sources=["drex"])
    assert len(drex) > 0
    assert drex[keys.OBS].dtype == torch.uint8 and drex[keys.OBS].shape[-3:] == (1, 16, 16)
    assert drex[keys.LATENT].shape[-1] == 16 + 4
    assert res["num_queries"] == 2  # the D-REX pairs take nothing from the label budget


def test_replay_plans_from_frames_with_the_runs_planner_and_draws_the_frames_it_saw(first, tmp_path):
    import numpy as np
    from PIL import Image

    from moprl_recipes import replay
    from moprl_recipes.frames import pair_frames

    run_dir, res = first
    out = replay.replay(run_dir, gif=tmp_path / "eval.gif", size=48, threads=1)
    assert out["episodes"] == 2 and out["eval/return"] == pytest.approx(res["eval/return"], abs=1e-5)
    assert Image.open(out["gif"]).size == (48, 48)
    pairs = PreferenceDataset(run_dir / "preferences").as_tensordict(answered_only=True)
    from moprl_recipes.domain_config import make_domain
    from moprl_recipes.run_folder import open_run

    domain = make_domain(open_run(run_dir, need_checkpoint=True).cfg)
    a, b = (list(domain.render_frames(pairs[0][keys.OBS][i], size=32)) for i in (0, 1))
    both = pair_frames(a, b, gap=4)
    assert len(both) == 4 and both[0].shape == (32, 68, 3) and np.array_equal(both[1][:, :32], a[1])
