"""The MoP-RL loop and recipe: smoke run, ground-truth leak, kill-and-resume, config errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from moprl import keys
from moprl.envs import MazeEnv
from moprl_recipes import factories as F

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")

TINY = [
    "exploration.num_trajectories=12",
    "dynamics.num_cells=32", "dynamics.depth=2", "dynamics.epochs=3", "dynamics.batch_size=64",
    "reward.num_cells=32", "reward.depth=2", "reward.epochs=3",
    "planner.horizon=5", "planner.iterations=3", "planner.population=32", "planner.elites=4",
    "train.num_episodes=3", "train.queries_per_episode=2", "train.max_queries=5", "train.m_keep=3",
    "train.rnd_update_steps=5", "query.pool_size=10",
    "eval.every=3", "eval.num_rollouts=2",
    "domain.env.horizon=6", "logger=csv", "progress=false", "threads=1",
]


def _cfg(run_dir, *extra):
    """The tiny config in ``run_dir``, with its own worlds folder there (two runs of one test do not share one)."""
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[*TINY, f"run_dir={run_dir}", f"worlds_dir={run_dir}/worlds", *extra])


def _run(cfg):
    from moprl_recipes.mop_rl.main import run

    return run(cfg)


def test_smoke_run_writes_results_and_plots(tmp_path):
    res = _run(_cfg(tmp_path))
    assert res["episodes"] == 3 and res["num_queries"] == 5  # 2 + 2 + 1: the budget caps it
    assert 0.0 <= res["eval/success_rate"] <= 1.0
    assert res["env_steps_training"] == 3 * 6 and res["env_steps_exploration"] == 12 * 6
    saved = json.loads((tmp_path / "results.json").read_text())
    for field in ("eval/success_rate", "env_steps", "num_queries", "seed", "config"):
        assert field in saved
    for png in ("learning_curve.png", "eval_trajectories.png", "query_pairs.png"):
        assert (tmp_path / png).stat().st_size > 1000
    assert (tmp_path / "checkpoints" / "LATEST").exists()
    assert torch.get_num_threads() == 1  # evaluation's SerialEnv must not change the thread count


class _ZeroRewardMaze(MazeEnv):
    def _step(self, tensordict):
        out = super()._step(tensordict)
        out.set(keys.REWARD, torch.zeros_like(out.get(keys.REWARD)))
        return out


def test_resume_false_starts_afresh_and_keeps_the_old_labels_aside(tmp_path):
    first = _run(_cfg(tmp_path, "resume=false"))
    old_chunks = {p.name: p.read_bytes() for p in (tmp_path / "preferences").glob("chunk-*.pt")}
    assert old_chunks
    second = _run(_cfg(tmp_path, "resume=false"))
    # the second run asked its own 5 queries (it did not count the first run's labels against its budget) ...
    assert second["num_queries"] == 5 and len(list((tmp_path / "preferences").glob("chunk-*.pt"))) == len(old_chunks)
    # ... and, being seeded the same and reading nothing of the first, ended where the first did
    assert second["eval/success_rate"] == first["eval/success_rate"]
    assert second["eval/return"] == pytest.approx(first["eval/return"])
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("preferences.old-")]
    assert len(aside) == 1 and {p.name: p.read_bytes() for p in aside[0].glob("chunk-*.pt")} == old_chunks
    assert any(p.name.startswith("checkpoints.old-") for p in tmp_path.iterdir())


def test_resume_with_more_episodes_extends_the_saved_buffers(tmp_path):
    # the buffers' capacities grow with train.num_episodes (and train.keep_steps): resuming a finished
    # run with a bigger budget reads the smaller saved buffers and goes on from the last checkpoint
    first = _run(_cfg(tmp_path, "train.num_episodes=2"))
    assert first["episodes"] == 2
    more = _run(_cfg(tmp_path, "train.num_episodes=3"))
    assert more["episodes"] == 3 and more["env_steps_training"] == 3 * 6
    assert more["num_queries"] == 5 and more["env_steps_exploration"] == first["env_steps_exploration"]


def test_load_replay_buffer_refills_a_buffer_of_another_capacity(tmp_path):
    from tensordict import TensorDict
    from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

    from moprl.algorithms.checkpoint import load_replay_buffer

    for storage in (LazyMemmapStorage, LazyTensorStorage):
        folder = tmp_path / storage.__name__
        saved = TensorDictReplayBuffer(storage=storage(8))
        saved.extend(TensorDict({"x": torch.arange(5.0)}, [5]))
        saved.dumps(folder)
        for capacity in (8, 12):
            rb = TensorDictReplayBuffer(storage=storage(capacity))
            load_replay_buffer(folder, rb)
            assert len(rb) == 5 and rb[:5]["x"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
            rb.extend(TensorDict({"x": torch.full((3,), 9.0)}, [3]))  # writing goes on after the saved rows
            assert rb[:8]["x"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 9.0, 9.0, 9.0]
        with pytest.raises(ValueError, match="more than this buffer's capacity"):
            load_replay_buffer(folder, TensorDictReplayBuffer(storage=storage(3)))


def _learned_state(run_dir):
    from moprl.algorithms.checkpoint import CheckpointDir

    state, _ = CheckpointDir(run_dir / "checkpoints").load_latest()
    return state


def test_ground_truth_does_not_leak_into_training(tmp_path, monkeypatch):
    _run(_cfg(tmp_path / "real", "eval.num_rollouts=1"))
    from moprl.domains import DOMAINS

    monkeypatch.setattr(DOMAINS["maze_lowdim"], "env_cls", _ZeroRewardMaze)
    _run(_cfg(tmp_path / "zero", "eval.num_rollouts=1"))
    a, b = _learned_state(tmp_path / "real"), _learned_state(tmp_path / "zero")
    for part in ("reward_model", "dynamics", "rnd"):
        for name, tensor in a[part].items():
            assert torch.equal(tensor, b[part][name]), f"{part}.{name} differs"
    from moprl.preferences.dataset import PreferenceDataset

    la = PreferenceDataset(tmp_path / "real" / "preferences").as_tensordict()
    lb = PreferenceDataset(tmp_path / "zero" / "preferences").as_tensordict()
    assert torch.equal(la[keys.PREF_LABEL], lb[keys.PREF_LABEL])
    assert torch.equal(la[keys.OBS], lb[keys.OBS])


def _recipe_cmd(run_dir, *extra):
    return [sys.executable, "-m", "moprl_recipes.mop_rl", *TINY, f"run_dir={run_dir}", f"worlds_dir={run_dir}/worlds",
            *extra]


def test_sigkill_mid_training_resumes_without_losing_labels(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), WANDB_MODE="offline")
    extra = ["train.num_episodes=6", "train.max_queries=10", "eval.every=6"]
    proc = subprocess.Popen(_recipe_cmd(tmp_path, *extra), cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    latest = tmp_path / "checkpoints" / "LATEST"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if latest.exists() and "000002" in latest.read_text():
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    chunks_before = {p.name: p.read_bytes() for p in (tmp_path / "preferences").glob("chunk-*.pt")}
    assert chunks_before, "no label was written before the kill"
    out = subprocess.run(_recipe_cmd(tmp_path, *extra), cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "success_rate=" in out.stdout
    for name, data in chunks_before.items():  # every label written before the kill survives unchanged
        assert (tmp_path / "preferences" / name).read_bytes() == data
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["episodes"] == 6 and res["num_queries"] == 10
    # candidates keep one episode id per real episode across the resume (a fresh collector's
    # trajectory ids restart at 0; the checkpointed counter offsets them)
    from moprl.algorithms.checkpoint import CheckpointDir

    _, path = CheckpointDir(tmp_path / "checkpoints").load_latest()
    cands = F.make_candidates_buffer(6 * 3 * 3)  # num_episodes x m_keep x CEM iterations, as the recipe sizes it
    assert CheckpointDir.load_buffer(path, "candidates", cands)
    stored = cands[: len(cands)]
    assert stored.get(keys.EPISODE_ID).unique().numel() == stored.get(keys.START_ID).unique().numel() == 6


def test_online_dynamics_refit_fits_the_training_transitions_better(tmp_path):
    # train.dynamics_update_every=1 refits the model on exploration + training transitions after every
    # episode: the final model (in the checkpoint) predicts the real training steps better than the
    # exploration fit (dynamics.pt) does, and off (0; Maze-LowDim's default is 1) the checkpoint keeps the
    # exploration fit
    from moprl.algorithms.checkpoint import CheckpointDir
    from moprl.models import DynamicsModel
    from moprl_recipes.evaluation_tools import trained_dynamics

    cfg = _cfg(tmp_path / "on", "train.dynamics_update_every=1", "eval.num_rollouts=1")
    res = _run(cfg)
    explored = trained_dynamics(cfg, tmp_path / "on", final=False)
    final = trained_dynamics(cfg, tmp_path / "on")
    state, ckpt = CheckpointDir(tmp_path / "on" / "checkpoints").load_latest()
    assert state["dynamics_trainer"]["optimizer"]["state"]  # the refits' AdamW moments, for a resume
    rb = F.make_transitions_buffer(1000)
    assert CheckpointDir.load_buffer(ckpt, "transitions", rb)
    online = rb[res["env_steps_exploration"] : len(rb)]
    assert online.shape[0] == 3 * 6

    def error(model):  # one-step squared error in the env's units (the two normalisers differ)
        with torch.no_grad():
            pred, _ = model.predict(online.get(keys.OBS), online.get(keys.ACTION))
        return float((pred - online.get(keys.NEXT_OBS)).pow(2).mean())

    assert error(final) < error(explored)
    # a resume with one more episode restores the refits' optimiser and refits once more
    more = _run(_cfg(tmp_path / "on", "train.dynamics_update_every=1", "eval.num_rollouts=1", "train.num_episodes=4"))
    assert more["episodes"] == 4
    after = _learned_state(tmp_path / "on")["dynamics"]
    assert any(not torch.equal(after[k], v) for k, v in state["dynamics"].items())
    res_off = _run(_cfg(tmp_path / "off", "train.dynamics_update_every=0", "eval.num_rollouts=1"))
    kept = _learned_state(tmp_path / "off")["dynamics"]
    assert _learned_state(tmp_path / "off")["dynamics_trainer"] is None
    for name, tensor in DynamicsModel.load(Path(res_off["world"]) / "dynamics.pt").state_dict().items():
        assert torch.equal(tensor, kept[name]), name


def test_dynamics_refits_stop_after_dynamics_update_until(tmp_path):
    # refits after episodes 1 and 2 only: episode 3's refit is skipped, so the final dynamics equals the
    # dynamics of a run stopped after episode 2, and a third episode leaves them unchanged
    two = _cfg(tmp_path / "two", "train.dynamics_update_every=1", "train.dynamics_update_until=2",
               "eval.num_rollouts=1", "train.num_episodes=2", "eval.episodes=[2]")
    three = _cfg(tmp_path / "three", "train.dynamics_update_every=1", "train.dynamics_update_until=2",
                 "eval.num_rollouts=1", "train.num_episodes=3", "eval.episodes=[3]")
    every = _cfg(tmp_path / "every", "train.dynamics_update_every=1", "eval.num_rollouts=1",
                 "train.num_episodes=3", "eval.episodes=[3]", "train.dynamics_update_until=null")
    for cfg in (two, three, every):
        _run(cfg)
    at_two = _learned_state(tmp_path / "two")["dynamics"]
    at_three = _learned_state(tmp_path / "three")["dynamics"]
    refit_three = _learned_state(tmp_path / "every")["dynamics"]
    for name, tensor in at_two.items():
        assert torch.equal(tensor, at_three[name]), name
    assert any(not torch.equal(t, refit_three[k]) for k, t in at_two.items())
    # a null key keeps the config hash of runs made before the option existed (the key absent)
    from moprl_recipes.run_identity import config_hash

    assert config_hash(every) == config_hash(_cfg(tmp_path / "every", "train.dynamics_update_every=1",
                                                   "eval.num_rollouts=1", "train.num_episodes=3",
                                                   "eval.episodes=[3]", "~train.dynamics_update_until"))
    assert config_hash(three) != config_hash(every)


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.dynamics_update_until=-1", "train.dynamics_update_until"),
        ("domain.name=nowhere", "domain.name"),
        ("train.num_episodes=-1", "train.num_episodes"),
        ("planner.population=abc", "planner.population"),
        ("labeler.mode=maybe", "labeler.mode"),
        ("planner.elites=500", "planner.elites"),
        ("train.keep_steps=0", "train.keep_steps"),
        ("train.keep_steps=1000", "train.keep_steps"),
        ("train.dynamics_update_every=-1", "train.dynamics_update_every"),
    ],
)
def test_bad_config_fails_up_front_with_one_clear_error(tmp_path, override, message):
    cfg = _cfg(tmp_path, override)
    with pytest.raises(F.ConfigError, match=message):
        F.validate_mop_rl(cfg)
    assert not (tmp_path / "worlds").exists()


def test_bad_demo_refit_switch_fails_up_front(tmp_path):
    cfg = _cfg(tmp_path, "demos=scripted", "demos.in_refit=maybe")
    with pytest.raises(F.ConfigError, match="demos.in_refit"):
        F.validate_mop_rl(cfg)


def test_recipe_cli_reports_config_error(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(_recipe_cmd(tmp_path, "train.num_episodes=-3"), cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "train.num_episodes must be >= 0" in out.stderr


@pytest.mark.parametrize("in_refit", [False, True])
def test_demos_switch_on_drex_pretraining_without_eating_the_query_budget(tmp_path, in_refit):
    res = _run(_cfg(tmp_path, "demos=scripted", "demos.rollouts_per_level=2", "demos.max_pairs=40",
                    f"demos.in_refit={str(in_refit).lower()}"))
    from moprl.preferences.dataset import PreferenceDataset

    counts = PreferenceDataset(tmp_path / "preferences").counts()
    assert counts["drex"] == 40 and counts["synthetic"] == 5
    assert res["num_queries"] == 5
    logged = {p.stem for p in (tmp_path / "logs").rglob("*.csv")}
    assert any("gt_pair_accuracy" in name for name in logged), logged
    # the online refits see the D-REX pairs only with demos.in_refit=true (the paper: they initialise it)
    (num_pairs,) = list((tmp_path / "logs").rglob("reward/train/num_pairs.csv"))
    fitted = [float(line.split(",")[1]) for line in num_pairs.read_text().split()]
    assert len(fitted) == 3
    if in_refit:
        assert min(fitted) >= 40
    else:
        assert max(fitted) <= counts["synthetic"]



def test_evaluation_reports_progress_once_per_step():
    import functools

    from torchrl.envs.utils import RandomPolicy

    from moprl.algorithms.evaluation import evaluate_policy

    make_env = functools.partial(MazeEnv, stepping="coarse", horizon=4)
    seen: list[int] = []
    evaluate_policy(make_env, RandomPolicy(make_env().action_spec.expand(3, 2)), 3, 4, progress=seen.append)
    assert seen == [1, 2, 3, 4]


def test_evaluation_with_and_without_the_rnd_bonus(tmp_path):
    """``eval.compare_rnd_bonus`` evaluates both objectives on the same starts; a dominant bonus changes the
    plans; a bad value is refused up front."""
    res = _run(_cfg(tmp_path, "eval.rnd_bonus=false", "eval.compare_rnd_bonus=true", "reward.rnd.weight=1000"))
    last = res["history"][-1]
    for k in ("success_rate", "return"):
        assert f"eval/{k}" in last and f"eval/rnd_bonus/{k}" in last
    assert last["eval/return"] != last["eval/rnd_bonus/return"]
    with pytest.raises(F.ConfigError, match="eval.rnd_bonus"):
        F.validate_mop_rl(_cfg(tmp_path / "bad", "eval.rnd_bonus=3"))
