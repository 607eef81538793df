"""Resume is exact: a run SIGKILLed after checkpoint k and resumed equals an uninterrupted run, bit for bit.

Out of scope: the multi-process, distributed and Ray backends. Their planners and envs live in
worker processes whose generators TorchRL's collectors neither expose nor restore, and with
``sync=false`` which worker finishes first depends on timing; they resume with counters, models,
buffers and labels intact, but not bit for bit.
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

from moprl import keys
from moprl.algorithms.checkpoint import CheckpointDir
from moprl.preferences.dataset import PreferenceDataset

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY  # noqa: E402

# kills its own process with SIGKILL right after checkpoint KILL_AT is on disk (-1: never)
HARNESS = """
import os, signal, sys
from moprl.algorithms import mop_rl
kill_at = int(os.environ["KILL_AT"])
save = mop_rl.MoPRL.save_checkpoint
def save_then_die(self):
    save(self)
    if self.episode == kill_at:
        os.kill(os.getpid(), signal.SIGKILL)
mop_rl.MoPRL.save_checkpoint = save_then_die
from moprl_recipes.mop_rl.main import main
main()
"""

PATHS = {
    "rnd_bonus": [],  # the defaults: the RND bonus in the planning reward, updated every episode
    "drex": ["demos=scripted", "demos.rollouts_per_level=2", "demos.max_pairs=40"],
    "dynamics_refits": ["train.dynamics_update_every=1"],
    # query candidates also planned from seen states (at most one pair an episode from them): their draws
    # come from the checkpointed generators
    "model_starts": ["query.model_starts=2", "query.model_start_queries=1"],
    # the first episode planned on the bonus alone (the switch follows the checkpointed dataset)
    "explore_before_fit": ["train.explore_before_fit=true"],
    # refits validated on fixed trajectories: the split's seed travels in the checkpoint
    "dynamics_refits_open_loop": ["train.dynamics_update_every=1", "train.dynamics_refit_val_horizon=3"],
}


def _launch(tmp_path: Path, run_dir: Path, extra: list[str], kill_at: int) -> subprocess.CompletedProcess:
    script = tmp_path / "harness.py"
    script.write_text(HARNESS)
    env = dict(os.environ, PYTHONPATH=str(ROOT), WANDB_MODE="offline", KILL_AT=str(kill_at))
    args = [*TINY, "train.num_episodes=4", "train.max_queries=7", "eval.every=2", "eval.num_rollouts=2",
            f"run_dir={run_dir}", f"worlds_dir={run_dir}/worlds", *extra]
    return subprocess.run([sys.executable, str(script), *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)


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


def _history(run_dir: Path) -> list[dict]:
    res = json.loads((run_dir / "results.json").read_text())
    return [{k: v for k, v in h.items() if not k.startswith("time/")} for h in res["history"]]


@pytest.mark.parametrize("path", sorted(PATHS))
def test_sigkill_after_checkpoint_then_resume_equals_an_uninterrupted_run(tmp_path, path):
    extra = PATHS[path]
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    out = _launch(tmp_path, whole, extra, kill_at=-1)
    assert out.returncode == 0, out.stderr[-3000:]

    out = _launch(tmp_path, cut, extra, kill_at=2)
    assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
    assert "000002" in (cut / "checkpoints" / "LATEST").read_text()
    chunks = {p.name: p.read_bytes() for p in (cut / "preferences").glob("chunk-*.pt")}
    out = _launch(tmp_path, cut, extra, kill_at=-1)
    assert out.returncode == 0, out.stderr[-3000:]
    # it resumed (episode counter and models from checkpoint 2), it did not start again
    assert "resumed from checkpoint ckpt-000002 (episode 2)" in out.stderr, out.stderr[-3000:]
    for name, data in chunks.items():
        assert (cut / "preferences" / name).read_bytes() == data

    # the same pairs and labels, in the same order
    a = PreferenceDataset(whole / "preferences").as_tensordict()
    b = PreferenceDataset(cut / "preferences").as_tensordict()
    assert a.batch_size == b.batch_size and a.batch_size[0] > 0
    for key in a.keys(True, True):
        if "time" in str(key):
            continue
        assert torch.equal(a.get(key), b.get(key)), f"dataset {key} differs"
    assert len(list((whole / "preferences").glob("chunk-*.pt"))) == len(list((cut / "preferences").glob("chunk-*.pt")))

    # the same final models, optimisers and generator states
    sa, _ = CheckpointDir(whole / "checkpoints").load_latest()
    sb, _ = CheckpointDir(cut / "checkpoints").load_latest()
    assert sa["episode"] == sb["episode"] == 4
    ta, tb = dict(_tensors(sa)), dict(_tensors(sb))
    assert ta.keys() == tb.keys()
    for name, tensor in ta.items():
        assert torch.equal(tensor, tb[name]), f"checkpoint {name} differs"
    for part in ("reward_model", "rnd", "dynamics"):
        assert any(name.startswith(f"/{part}/") for name in ta), part

    # the same evaluations (the one at episode 2 was killed before it ran: the resume runs it)
    ha, hb = _history(whole), _history(cut)
    assert [h["episode"] for h in ha] == [2, 4]
    assert ha == hb
    for field in ("num_queries", "num_labels", "env_steps", "model_steps", "eval/success_rate", "eval/return"):
        assert json.loads((whole / "results.json").read_text())[field] == json.loads(
            (cut / "results.json").read_text())[field], field
    if path == "drex":
        assert a.get(keys.PREF_LABEL).shape[0] >= 40
