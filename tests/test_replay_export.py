"""Using a finished run: replay its planner (success rate, GIF) and export its labels (JSON Lines, CSV).

The fast tests check the refusals, the frames and the CSV layout on hand-made folders; the slow
ones run the MoP-RL recipe once at a tiny budget and use its folder.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict

from moprl import keys
from moprl.algorithms.checkpoint import CheckpointDir
from moprl.domains import make_domain
from moprl.preferences.audit import AuditLog
from moprl.preferences.dataset import PreferenceDataset
from moprl_recipes import export_labels, replay
from moprl_recipes.frames import trajectory_frames, view_frames
from moprl_recipes.run_folder import RunFolderError, open_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY  # noqa: E402


def _fake_run(folder: Path, episodes: int = 2, planner: bool = True, checkpoint: bool = True) -> Path:
    """A run folder by hand: config.yaml, results.json, one checkpoint, and three labelled pairs with audit."""
    folder.mkdir(parents=True)
    cfg = {"seed": 0, "threads": 1, "train": {"num_episodes": episodes}, "eval": {"num_rollouts": 2, "seed": 5},
           "domain": {"name": "maze_lowdim", "episode_length": 4, "env": {"horizon": 4}}}
    if planner:
        cfg |= {"planner": {"horizon": 3}, "reward": {"num_members": 2}}
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    (folder / "results.json").write_text(json.dumps({"episodes": episodes}))
    if checkpoint:
        CheckpointDir(folder / "checkpoints").save(episodes, {"episode": episodes})
    obs = torch.randn(3, 2, 4, 2)
    pairs = TensorDict({keys.OBS: obs, keys.ACTION: torch.zeros(3, 2, 4, 2),
                        keys.PREF_LABEL: torch.tensor([1.0, 0.0, 0.5]),
                        keys.PREF_MASK: torch.tensor([True, True, False]),
                        keys.QUERY_ID: torch.tensor([[0, 0], [0, 1], [1, 0]]),
                        keys.START_OBS: torch.arange(12.0).reshape(3, 2, 2),
                        keys.EPISODE_ID: torch.tensor([[0, 0], [0, 0], [1, 1]])}, [3])
    PreferenceDataset(folder / "preferences").append(pairs, "human", "alice")
    AuditLog(folder / "audit").append(TensorDict({keys.TRUE_RETURN: torch.tensor([[1.0, 2.0], [3.0, 4.0],
                                                                                  [5.0, 6.0]])}, [3]), 0)
    return folder


# ------------------------------------------------------------------------------------------- fast
def test_a_folder_that_is_not_a_finished_run_is_one_clear_error(tmp_path):
    with pytest.raises(RunFolderError, match="is not a folder"):
        open_run(tmp_path / "nowhere")
    with pytest.raises(RunFolderError, match="no config.yaml"):
        open_run(tmp_path)
    no_ckpt = _fake_run(tmp_path / "no_ckpt", checkpoint=False)
    with pytest.raises(RunFolderError, match="holds no checkpoint"):
        open_run(no_ckpt)
    run = _fake_run(tmp_path / "run", episodes=2)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["train"]["num_episodes"] = 5  # the run was resumed with a bigger budget and has not caught up
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(RunFolderError, match=r"has not finished \(its latest checkpoint holds episode 2 of 5\)"):
        open_run(run)
    assert not open_run(run, allow_unfinished=True).finished
    pebble = _fake_run(tmp_path / "pebble", planner=False)
    with pytest.raises(RunFolderError, match="not a MoP-RL run"):
        replay.replay(pebble)


def test_the_command_lines_exit_2_with_one_line(tmp_path, capsys):
    assert replay.main([f"run_dir={tmp_path}"]) == 2
    assert export_labels.main(["--run-dir", str(tmp_path), "--format", "csv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") and "no config.yaml" in line for line in err)


def test_export_of_a_hand_made_run_holds_every_label_and_its_metadata(tmp_path, capsys):
    run = _fake_run(tmp_path / "seed0-abc")
    recs = export_labels.label_records(run)
    assert [r["query_id"] for r in recs] == ["seed0_abc-e0-q0", "seed0_abc-e0-q1", "seed0_abc-e1-q0"]
    assert [r["preferred"] for r in recs] == ["first", "second", None]  # the third was skipped
    assert [r["answered"] for r in recs] == [True, True, False]
    assert {(r["source"], r["labeler"]) for r in recs} == {("human", "alice")}
    assert recs[2]["segments"][1]["start_obs"] == [10.0, 11.0] and recs[2]["segments"][1]["episode_id"] == 1
    assert recs[1]["audit"] == {"true_return": {"first": 3.0, "second": 4.0}}
    assert all(s["length"] == 4 and "observation" not in s for r in recs for s in r["segments"])
    assert export_labels.main([f"run_dir={run}", "--format=csv", f"out={tmp_path / 'l.csv'}", "answered_only=true"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "l.csv")))
    assert [r["query_id"] for r in rows] == ["seed0_abc-e0-q0", "seed0_abc-e0-q1"]
    assert rows[0]["second_start_obs_1"] == "3.0" and rows[1]["audit_true_return_second"] == "4.0"
    assert export_labels.main([f"run_dir={run}", "--sources", "drex"]) == 0
    assert capsys.readouterr().out == ""
    with pytest.raises(RunFolderError, match="unknown sources"):
        export_labels.label_records(run, sources=["robot"])


def test_csv_refuses_per_step_arrays():
    assert export_labels.main(["run_dir=.", "--format", "csv", "--with-trajectories"]) == 2
    with pytest.raises(ValueError, match="per-step array"):
        export_labels.flatten_record({"segments": [{"observation": [[0.0, 1.0]]}, {"observation": [[1.0, 0.0]]}]})


def test_frames_come_from_the_domain_map_or_series():
    maze = make_domain("maze_lowdim")
    path = torch.stack([torch.linspace(-0.2, 0.2, 5), torch.zeros(5)], -1)
    frames = trajectory_frames(maze, path, size=80)
    assert len(frames) == 5 and frames[0].shape == (80, 80, 3) and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])  # the agent moved
    itch = make_domain("itch", horizon=4)
    series = trajectory_frames(itch, torch.rand(4, 4), size=64)
    assert len(series) == 4 and not np.array_equal(series[0], series[-1])  # the cursor moved
    with pytest.raises(ValueError, match="nothing to draw"):
        view_frames({"view": "empty", "steps": 2})


# ------------------------------------------------------------------------------------------- slow
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    from hydra import compose, initialize_config_dir

    from moprl_recipes.mop_rl.main import run

    folder = tmp_path_factory.mktemp("runs") / "seed0-tiny"
    threads = torch.get_num_threads()
    with initialize_config_dir(config_dir=str(ROOT / "moprl_recipes" / "conf"), version_base="1.3"):
        cfg = compose("mop_rl", overrides=[*TINY, f"run_dir={folder}", f"worlds_dir={folder.parent}/worlds"])
    run(cfg)
    torch.set_num_threads(threads)
    return folder


@pytest.mark.slow
def test_replay_plans_the_runs_episodes_and_writes_a_gif_of_one(tiny_run, capsys):
    from PIL import Image, ImageSequence

    res = replay.replay(tiny_run, episodes=3, seed=7, threads=torch.get_num_threads(), size=64)
    assert len(res["success"]) == 3 and res["eval/success_rate"] == pytest.approx(np.mean(res["success"]))
    assert res["checkpoint_episode"] == 3 and res["shown"] == (res["success"].index(True) if any(res["success"]) else 0)
    gif = Image.open(res["gif"])
    assert Path(res["gif"]) == tiny_run / "replay_seed7.gif"
    # the start and every step of a 6-step episode, at 10 frames a second: a GIF merges a frame that repeats the
    # one before (the agent at rest against a wall) into its predecessor's duration, so count the time shown
    durations = [frame.info["duration"] for frame in ImageSequence.Iterator(gif)]
    assert sum(durations) == pytest.approx((6 + 1) * 100) and gif.n_frames <= 6 + 1 and gif.size == (64, 64)
    again = replay.replay(tiny_run, episodes=3, seed=7, gif=None, threads=torch.get_num_threads())
    assert again["eval/return"] == res["eval/return"] and again["gif"] is None  # the same command, the same figures
    other = replay.replay(tiny_run, episodes=3, seed=8, gif=None, threads=torch.get_num_threads())
    assert other["eval/return"] != res["eval/return"]  # other starts
    own = replay.replay(tiny_run, gif=None, threads=torch.get_num_threads())  # the run's own evaluation starts
    final = json.loads((tiny_run / "results.json").read_text())
    assert own["eval/return"] == pytest.approx(final["eval/return"], abs=1e-5)  # plans as its last evaluation did
    assert replay.main([f"run_dir={tiny_run}", "episodes=2", "gif=none", f"threads={torch.get_num_threads()}"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("success_rate=") and " episodes=2 seed=10000 checkpoint_episode=3 gif=None" in line


@pytest.mark.slow
def test_replay_refuses_a_run_without_its_world_or_not_finished(tiny_run, tmp_path):
    moved = tmp_path / "copied"
    shutil.copytree(tiny_run, moved, symlinks=True, ignore=shutil.ignore_patterns("world"))
    with pytest.raises(RunFolderError, match="holds no dynamics.pt"):
        replay.replay(moved, gif=None)
    cfg = yaml.safe_load((moved / "config.yaml").read_text())
    cfg["train"]["num_episodes"] = 9
    (moved / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(RunFolderError, match="episode 3 of 9"):
        replay.replay(moved, gif=None)


@pytest.mark.slow
def test_exported_labels_match_the_dataset_and_the_audit(tiny_run, tmp_path):
    pairs = PreferenceDataset(tiny_run / "preferences").as_tensordict()
    truth = AuditLog(tiny_run / "audit").align(pairs)
    assert export_labels.main([f"run_dir={tiny_run}", f"--out={tmp_path / 'l.jsonl'}", "--with-trajectories"]) == 0
    recs = [json.loads(line) for line in (tmp_path / "l.jsonl").read_text().splitlines()]
    assert len(recs) == len(pairs) == 5 and len({r["query_id"] for r in recs}) == 5
    assert [r["label"] for r in recs] == pairs[keys.PREF_LABEL].tolist()
    assert [r["answered"] for r in recs] == pairs[keys.PREF_MASK].tolist()
    assert [(r["episode"], r["query_rank"]) for r in recs] == [tuple(q) for q in pairs[keys.QUERY_ID].tolist()]
    for r, obs, start, true in zip(recs, pairs[keys.OBS], pairs[keys.START_OBS], truth[keys.PERCEIVED_RETURN],
                                   strict=True):
        assert [s["observation"] for s in r["segments"]] == obs.tolist()
        assert [s["start_obs"] for s in r["segments"]] == start.tolist()
        assert r["source"] == "synthetic" and r["segments"][0]["length"] == obs.shape[1]
        # the labeler is perfect: the preferred trajectory is the one with the larger perceived return
        if r["preferred"] in ("first", "second"):
            assert r["preferred"] == ("first" if true[0] > true[1] else "second")
        assert r["audit"]["perceived_return"] == {"first": true[0].item(), "second": true[1].item()}
    buf = io.StringIO()
    export_labels.write_records(export_labels.label_records(tiny_run), "csv", buf)
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert [float(r["label"]) for r in rows] == [r["label"] for r in recs]
    assert [float(r["first_start_obs_0"]) for r in rows] == [r["segments"][0]["start_obs"][0] for r in recs]
