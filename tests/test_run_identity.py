"""Run identity and damaged checkpoints: a run folder holds one config; a resume falls back past damage."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from moprl import keys
from moprl.algorithms.checkpoint import CheckpointDir, NoValidCheckpointError
from moprl.preferences.dataset import PreferenceDataset
from moprl_recipes.factories import ConfigError
from moprl_recipes.run_identity import config_differences, config_hash

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY  # noqa: E402


def _compose(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[*TINY, *overrides])


def _run(cfg):
    from moprl_recipes.mop_rl.main import run

    return run(cfg)


def _tree(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


def test_two_configs_with_one_seed_get_two_folders_two_results_and_one_world(tmp_path):
    a = _run(_compose("query.strategy=info_gain"))
    b = _run(_compose("query.strategy=random"))
    assert a["run_dir"] != b["run_dir"] and a["config_hash"] != b["config_hash"]
    root = tmp_path / "runs" / "mop_rl" / "maze_lowdim"
    assert {Path(a["run_dir"]).name, Path(b["run_dir"]).name} == {f"seed0-{a['config_hash']}", f"seed0-{b['config_hash']}"}
    assert Path(a["run_dir"]).parent == Path(b["run_dir"]).parent == root
    assert (root / "latest").resolve() == Path(b["run_dir"])  # the last run made
    for res, strategy in ((a, "info_gain"), (b, "random")):
        saved = json.loads((Path(res["run_dir"]) / "results.json").read_text())
        assert saved["config"]["query"]["strategy"] == strategy and saved["config_hash"] == res["config_hash"]
    pa = PreferenceDataset(Path(a["run_dir"]) / "preferences").as_tensordict()
    pb = PreferenceDataset(Path(b["run_dir"]) / "preferences").as_tensordict()
    assert not torch.equal(pa.get(keys.OBS), pb.get(keys.OBS))  # each asked its own pairs
    # the query strategy does not make a world: both runs used the one exploration + fit
    assert a["world"] == b["world"] and a["env_steps_exploration"] == b["env_steps_exploration"]
    assert len(list((tmp_path / "runs" / "worlds" / "maze_lowdim").iterdir())) == 1


def test_a_world_of_another_config_is_refused_not_reused(tmp_path):
    cfg = _compose(f"run_dir={tmp_path / 'run'}", f"worlds_dir={tmp_path / 'worlds'}")
    from moprl_recipes.mop_rl.main import world_dir

    res = _run(cfg)
    folder = world_dir(cfg)
    assert Path(res["world"]) == folder
    meta = json.loads((folder / "world.json").read_text())
    meta["config"]["dynamics.num_cells"] = 999  # as if written by another dynamics config
    (folder / "world.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"dynamics.num_cells \(world 999, now 32\)"):
        _run(_compose(f"run_dir={tmp_path / 'other'}", f"worlds_dir={tmp_path / 'worlds'}"))


def test_resuming_an_explicit_folder_with_another_config_fails_and_writes_nothing(tmp_path):
    run_dir = tmp_path / "run"
    _run(_compose(f"run_dir={run_dir}", f"worlds_dir={tmp_path / 'worlds'}"))
    before = _tree(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "moprl_recipes.mop_rl", *TINY, f"run_dir={run_dir}", f"worlds_dir={tmp_path / 'worlds'}",
           "reward.num_cells=16", "planner.horizon=4"]
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    errors = [line for line in out.stderr.splitlines() if line.startswith("config error:")]
    assert len(errors) == 1, out.stderr[-2000:]
    assert "reward.num_cells (saved 32, now 16)" in errors[0] and "planner.horizon (saved 5, now 4)" in errors[0]
    assert _tree(tmp_path) == before  # nothing written, nothing moved


def test_resumable_keys_leave_the_hash_alone():
    base = _compose()
    same = _compose("train.num_episodes=30", "eval.num_rollouts=7", "progress=true", "logger=wandb", "threads=2")
    assert config_hash(base) == config_hash(same) and config_differences(base, same) == []
    assert config_hash(base) != config_hash(_compose("train.max_queries=6"))


def _cut(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("damage", ["state", "buffer"])
def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_one_and_is_kept(tmp_path, damage):
    run_dir = tmp_path / "run"
    extra = [f"run_dir={run_dir}", f"worlds_dir={tmp_path / 'worlds'}"]
    _run(_compose(*extra, "train.num_episodes=2"))
    ck = CheckpointDir(run_dir / "checkpoints")
    latest = ck.latest()
    assert latest.name.startswith("ckpt-000002-") and ck.complete()[1].name.startswith("ckpt-000001-")
    if damage == "state":
        _cut(latest / "state.pt")
    else:  # the transitions buffer's data file, cut in half
        (big,) = sorted((latest / "transitions").rglob("*.memmap"), key=lambda p: -p.stat().st_size)[:1]
        _cut(big)
    damaged_bytes = {str(p.relative_to(latest)): p.read_bytes() for p in latest.rglob("*") if p.is_file()}
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "moprl_recipes.mop_rl", *TINY, *extra, "train.num_episodes=3"]
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    skipped = [line for line in out.stderr.splitlines() if line.startswith("skipped damaged checkpoint")]
    assert len(skipped) == 1 and latest.name in skipped[0], out.stderr[-3000:]
    assert "resumed from checkpoint ckpt-000001 (episode 1)" in out.stderr
    kept = run_dir / "checkpoints" / "damaged" / latest.name
    assert {str(p.relative_to(kept)): p.read_bytes() for p in kept.rglob("*") if p.is_file()} == damaged_bytes
    res = json.loads((run_dir / "results.json").read_text())
    assert res["episodes"] == 3


def test_no_checkpoint_that_loads_is_one_clear_error_naming_the_folder(tmp_path):
    ck = CheckpointDir(tmp_path / "checkpoints")
    for step in (1, 2):
        ck.save(step, {"w": torch.ones(3)})
    for path in ck.complete():
        _cut(path / "state.pt")
    with pytest.raises(NoValidCheckpointError, match=str(tmp_path / "checkpoints")):
        ck.load_latest()
    assert len(ck.complete()) == 2  # a reader moves nothing


def test_saving_a_step_again_never_leaves_a_moment_without_a_valid_checkpoint(tmp_path):
    ck = CheckpointDir(tmp_path, keep=2)
    first = ck.save(3, {"w": torch.zeros(1)})
    second = ck.save(3, {"w": torch.ones(1)})
    assert first != second and first.exists()  # the earlier save of the step is untouched while the new one lands
    state, path = ck.load_latest()
    assert path == second and state["w"].item() == 1.0
    ck.save(4, {"w": torch.full((1,), 2.0)})
    assert [p.name.split("-")[1] for p in ck.complete()] == ["000004", "000003"]
