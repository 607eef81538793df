"""PEBBLE resume is exact: a run SIGKILLed after checkpoint k and resumed equals an uninterrupted run, bit for bit.

The tiny recipe run has 4 unsupervised episodes (2 random) and 6 training episodes, with feedback
sessions before training episodes 0 and 2, and a checkpoint every 3 episodes (and one at the end).
It is killed right after checkpoint 3 (in the unsupervised phase, after the random warm-up) and,
in a second run, right after checkpoint 6 (after the first session and the critic reset, before
the evaluation that episode is due). Each resumed run must end with the same labels, models,
optimisers, generator states, replay buffer and evaluations as the uninterrupted run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from moprl.algorithms.checkpoint import CheckpointDir, load_replay_buffer
from moprl.preferences.dataset import PreferenceDataset

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_pebble import TINY  # noqa: E402

# kills its own process with SIGKILL right after checkpoint KILL_AT is on disk (-1: never)
HARNESS = """
import os, signal
from moprl.baselines import pebble
kill_at = int(os.environ["KILL_AT"])
save = pebble.PEBBLE.save_checkpoint
def save_then_die(self):
    save(self)
    if self.episode == kill_at:
        os.kill(os.getpid(), signal.SIGKILL)
pebble.PEBBLE.save_checkpoint = save_then_die
from moprl_recipes.pebble.main import main
main()
"""

ARGS = [*TINY, "train.num_episodes=6", "eval.episodes=[2]", "checkpoint_every=3", "plots=false"]


def _launch(tmp_path: Path, run_dir: Path, kill_at: int, *extra: str) -> subprocess.CompletedProcess:
    script = tmp_path / "harness.py"
    script.write_text(HARNESS)
    env = dict(os.environ, PYTHONPATH=str(ROOT), WANDB_MODE="offline", KILL_AT=str(kill_at), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(script), *ARGS, f"run_dir={run_dir}", *extra], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)


def _tensors(obj, prefix=""):
    """Every tensor in a nested state, by path."""
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _tensors(v, f"{prefix}/{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _tensors(v, f"{prefix}/{i}")


def _transitions(run_dir: Path) -> TensorDict:
    path = CheckpointDir(run_dir / "checkpoints").latest()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    load_replay_buffer(path / "transitions", rb)
    return rb[: len(rb)]


def _history(run_dir: Path) -> list[dict]:
    res = json.loads((run_dir / "results.json").read_text())
    return [{k: v for k, v in h.items() if not k.startswith("time/") and k != "wall_clock_s"} for h in res["history"]]


@pytest.mark.slow  # five short recipe runs in subprocesses: about 40 s
def test_sigkill_after_checkpoint_then_resume_equals_an_uninterrupted_run(tmp_path):
    whole = tmp_path / "whole"
    out = _launch(tmp_path, whole, -1)
    assert out.returncode == 0, out.stderr[-3000:]
    sa, _ = CheckpointDir(whole / "checkpoints").load_latest()
    assert sa["episode"] == 10 and sa["num_queries"] == 5 and sa["num_reward_updates"] == 2
    a = PreferenceDataset(whole / "preferences").as_tensordict()
    ta = dict(_tensors(sa))
    for part in ("agent", "reward_model", "reward_trainer", "entropy_stats", "states", "pairs", "rng"):
        assert any(name.startswith(f"/{part}/") or name == f"/{part}" for name in ta), part

    for kill_at in (3, 6):
        cut = tmp_path / f"cut{kill_at}"
        out = _launch(tmp_path, cut, kill_at)
        assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
        assert f"{kill_at:06d}" in (cut / "checkpoints" / "LATEST").read_text()
        chunks = {p.name: p.read_bytes() for p in (cut / "preferences").glob("chunk-*.pt")}
        out = _launch(tmp_path, cut, -1)
        assert out.returncode == 0, out.stderr[-3000:]
        assert f"resumed from checkpoint ckpt-{kill_at:06d} (episode {kill_at})" in out.stderr, out.stderr[-3000:]
        for name, data in chunks.items():  # no label written before the kill was lost or rewritten
            assert (cut / "preferences" / name).read_bytes() == data

        # the same pairs and labels, in the same order
        b = PreferenceDataset(cut / "preferences").as_tensordict()
        assert a.batch_size == b.batch_size and a.batch_size[0] == 5
        for key in a.keys(True, True):
            if "time" not in str(key):
                assert torch.equal(a.get(key), b.get(key)), f"kill at {kill_at}: dataset {key} differs"

        # the same final models, optimisers, running statistics, generator and host RNG states
        sb, _ = CheckpointDir(cut / "checkpoints").load_latest()
        tb = dict(_tensors(sb))
        assert ta.keys() == tb.keys()
        for name, tensor in ta.items():
            assert torch.equal(tensor, tb[name]), f"kill at {kill_at}: checkpoint {name} differs"
        assert {k: v for k, v in sa.items() if not isinstance(v, (dict, torch.Tensor))} == {
            k: v for k, v in sb.items() if not isinstance(v, (dict, torch.Tensor))}

        # the same replay buffer (transitions and learned rewards)
        ra, rb = _transitions(whole), _transitions(cut)
        assert ra.batch_size == rb.batch_size == torch.Size([60])
        for key in ra.keys(True, True):
            assert torch.equal(ra.get(key), rb.get(key)), f"kill at {kill_at}: buffer {key} differs"

        # the same evaluations (the one due at training episode 2 was killed before it ran: the resume runs it)
        assert [h["episode"] for h in _history(whole)] == [2, 6]
        assert _history(whole) == _history(cut)
        ra_, rb_ = (json.loads((d / "results.json").read_text()) for d in (whole, cut))
        for field in ("num_queries", "num_labels", "env_steps", "env_steps_unsup", "sac_updates",
                      "eval/success_rate", "eval/return"):
            assert ra_[field] == rb_[field], f"kill at {kill_at}: {field}"


@pytest.mark.slow  # two short recipe runs in subprocesses
def test_resume_false_sets_the_earlier_run_aside(tmp_path):
    run = tmp_path / "run"
    out = _launch(tmp_path, run, 3)
    assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
    out = _launch(tmp_path, run, -1, "resume=false", "train.num_episodes=1", "eval.episodes=[1]")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "resumed from" not in out.stderr
    assert len(list(run.glob("checkpoints.old-*"))) == 1
    sb, _ = CheckpointDir(run / "checkpoints").load_latest()
    assert sb["episode"] == 5  # started afresh: 4 unsupervised + 1 training episode


def _algo(checkpoint_dir: Path, dataset=None, **kwargs):
    """A tiny PEBBLE with per-episode env seeds (as the recipe makes its envs), fresh generators each call."""
    import functools

    from moprl.baselines import PEBBLE, SACAgent, TanhRewardEnsemble
    from moprl.envs import MazeEnv
    from moprl.envs.ground_truth import maze_reward
    from moprl.preferences import RewardTrainer, SyntheticLabeler
    from moprl_recipes.domain_config import make_seeded_env

    torch.manual_seed(0)
    make_env = functools.partial(make_seeded_env, functools.partial(MazeEnv, stepping="coarse", horizon=5))
    agent = SACAgent(2, make_env().action_spec_unbatched, num_cells=16, depth=1, target_update_every=2)
    reward = TanhRewardEnsemble(2, num_cells=16, depth=1)
    trainer = RewardTrainer(reward, epochs=1, batch_size=4, generator=torch.Generator().manual_seed(1))
    labeler = SyntheticLabeler(maze_reward, generator=torch.Generator().manual_seed(4), beta=5.0)  # noisy
    opts = dict(episode_length=5, unsup_episodes=3, random_episodes=1, batch_size=8, segment_len=3,
                queries_per_feed=2, feed_every=1, max_queries=5, max_reward_epochs=3, reset_updates=2,
                pool_episodes=2, normalize_reward_inputs=True, env_seed=3, generator=torch.Generator().manual_seed(2),
                checkpoint_dir=checkpoint_dir, checkpoint_every=2, dataset=dataset) | kwargs
    return PEBBLE(make_env, agent, reward, trainer, labeler, **opts)


@pytest.mark.parametrize("repeat", [1, 2])  # TorchRL's init_random_frames; HeldRandomWarmup
def test_a_resume_inside_the_random_warm_up_goes_on_as_the_uninterrupted_one(tmp_path, repeat):
    """Checkpoint after episode 2 of 3 random episodes: the resumed warm-up draws what the whole run drew."""
    opts = dict(unsup_episodes=4, random_episodes=3, random_action_repeat=repeat)
    whole = _algo(tmp_path / "whole", **opts)
    for _ in range(5):
        whole.train_episode()
    expected = whole.buffer[:].clone()
    whole.close()
    cut = _algo(tmp_path / "cut", **opts)
    for _ in range(2):
        cut.train_episode()
    cut.close()
    torch.manual_seed(123)
    resumed = _algo(tmp_path / "cut", **opts)
    assert resumed.resume() and resumed.episode == 2
    for _ in range(3):
        resumed.train_episode()
    data = resumed.buffer[:]
    for key in expected.keys(True, True):
        assert torch.equal(expected.get(key), data.get(key)), key
    resumed.close()


def test_a_resumed_loop_goes_on_as_the_uninterrupted_one(tmp_path):
    """In one process, every lever on (query pool, input normalisation, target-update period, noisy labels)."""
    whole = _algo(tmp_path / "whole")
    assert not whole.resume()  # no checkpoint yet: a fresh start
    for _ in range(7):
        whole.train_episode()
    final = (whole.agent.state_dict(), whole.reward_model.state_dict(), whole.buffer[:].clone())
    assert whole.num_queries == 5 and whole.num_reward_updates == 3
    whole.close()

    cut = _algo(tmp_path / "cut")
    for _ in range(4):  # checkpoints after episodes 2 and 4 (one feedback session in)
        cut.train_episode()
    cut.close()
    torch.manual_seed(123)  # the host RNG moves on elsewhere; the resume restores it
    resumed = _algo(tmp_path / "cut")
    assert resumed.resume() and resumed.episode == 4 and resumed.num_queries == 2
    for _ in range(3):
        resumed.train_episode()
    for a, b in zip(_tensors(final[0]), _tensors(resumed.agent.state_dict()), strict=True):
        assert a[0] == b[0] and torch.equal(a[1], b[1]), a[0]
    for name, t in final[1].items():
        assert torch.equal(t, resumed.reward_model.state_dict()[name]), name
    data = resumed.buffer[:]
    for key in final[2].keys(True, True):
        assert torch.equal(final[2].get(key), data.get(key)), key
    with pytest.raises(RuntimeError, match="before the first"):
        resumed.resume()
    resumed.close()


def test_labels_written_after_the_last_checkpoint_are_kept_and_counted(tmp_path):
    prefs = tmp_path / "preferences"
    run = _algo(tmp_path / "ckpt", PreferenceDataset(prefs, horizon=3))
    for _ in range(5):  # checkpoint 4 holds 2 labels; episode 5 asks 2 more, then the run stops before checkpoint 6
        run.train_episode()
    run.close()
    assert run.num_queries == 4 and len(PreferenceDataset(prefs)) == 4
    resumed = _algo(tmp_path / "ckpt", PreferenceDataset(prefs, horizon=3))
    assert resumed.resume() and resumed.episode == 4
    assert resumed.num_queries == 4 and resumed.num_labels == run.num_labels  # the 2 late labels count
    assert sum(p.batch_size[0] for p in resumed._pairs) == 4
    while resumed.num_queries < 5 or resumed.train_episodes < 3:
        resumed.train_episode()
    assert resumed.num_queries == 5 and len(PreferenceDataset(prefs)) == 5  # the budget holds; nothing lost
    resumed.close()
