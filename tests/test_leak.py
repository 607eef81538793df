"""Nothing of the ground truth travels with the learner's data: the audit record, and a labeler-side canary."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from moprl import keys
from moprl.envs.ground_truth import maze_reward
from moprl.preferences import audit as audit_mod
from moprl.preferences.audit import AUDIT_FORMAT, AuditLog
from moprl.preferences.dataset import GROUND_TRUTH_KEYS, PreferenceDataset
from moprl.preferences.labelers import PERCEIVED_RETURN, SyntheticLabeler

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "moprl_recipes" / "conf")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mop_rl import TINY as _TINY  # noqa: E402

TINY = [o for o in _TINY if not o.startswith("eval.num_rollouts=")] + ["eval.num_rollouts=1"]


def _record(n: int, fill: float = 1.0) -> TensorDict:
    return TensorDict({keys.TRUE_RETURN: torch.full((n, 2), fill), PERCEIVED_RETURN: torch.full((n, 2), fill)}, [n])


def _pairs(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({keys.OBS: torch.randn(n, 2, 3, 2, generator=g), keys.ACTION: torch.randn(n, 2, 3, 2, generator=g)},
                      [n])


# ------------------------------------------------------------------ AuditLog
def test_audit_files_load_with_weights_only_and_align_to_the_dataset(tmp_path):
    ds, log = PreferenceDataset(tmp_path / "preferences"), AuditLog(tmp_path / "audit")
    drex = _pairs(2, seed=1)
    drex.set(keys.PREF_LABEL, torch.ones(2))
    drex.set(keys.PREF_MASK, torch.ones(2, dtype=torch.bool))
    ds.append(drex, "drex", "drex")  # no audit: D-REX knows no ground truth
    lab = SyntheticLabeler(lambda o, a: o[..., 0], mode="skip", threshold=0.5)
    for seed in (2, 3):
        labelled = lab.label(_pairs(3, seed=seed))
        assert log.append(lab.pop_audit(), first_index=len(ds)) == len(ds)
        ds.append(labelled, lab.source, lab.labeler_id)
    assert [p.name for p in log.paths()] == ["audit-00000002.pt", "audit-00000005.pt"]
    blob = torch.load(log.paths()[0], weights_only=True)
    assert blob["format"] == AUDIT_FORMAT and blob["num_items"] == 3
    assert blob["data"][keys.PREF_INDEX].tolist() == [2, 3, 4]
    assert len(AuditLog(tmp_path / "audit")) == 6
    # the join: each stored pair gets its own true returns, a D-REX pair NaN
    pairs = ds.as_tensordict(answered_only=True)
    truth = log.align(pairs)
    assert truth.batch_size == pairs.batch_size
    expected = pairs.get(keys.OBS)[..., 0].sum(-1)
    synthetic = pairs.get(keys.PREF_SOURCE) == 0
    assert torch.allclose(truth[keys.TRUE_RETURN][synthetic], expected[synthetic])
    assert truth[keys.TRUE_RETURN][~synthetic].isnan().all()
    assert truth[keys.PREF_INDEX][~synthetic].tolist() == [-1, -1]
    assert torch.equal(truth[keys.PREF_INDEX][synthetic], pairs[keys.PREF_INDEX][synthetic])


def test_audit_append_defaults_rewrites_and_refusals(tmp_path):
    log = AuditLog(tmp_path)
    assert log.append(_record(0)) is None and not log.paths()  # nothing to write
    assert log.append(_record(2)) == 0 and log.append(_record(3)) == 2  # next after the last row
    assert log.append(_record(3, fill=7.0), first_index=2) == 2  # the same pairs again (a resumed episode)
    td = log.as_tensordict()
    assert td[keys.PREF_INDEX].tolist() == [0, 1, 2, 3, 4]
    assert td[keys.TRUE_RETURN][2:].eq(7.0).all()
    with pytest.raises(ValueError, match="first_index"):
        log.append(_record(1), first_index=-1)
    with pytest.raises(ValueError, match="record"):
        log.append({"x": torch.zeros(1)})
    with pytest.raises(KeyError, match=keys.PREF_INDEX):
        log.align(_pairs(1))
    assert AuditLog(tmp_path / "empty").as_tensordict().batch_size == (0,)


def test_failed_audit_write_keeps_earlier_files_and_no_temp(tmp_path, monkeypatch):
    log = AuditLog(tmp_path)
    log.append(_record(2))

    def crashing_save(obj, f, *args, **kwargs):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(audit_mod.torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        log.append(_record(2))
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["audit-00000000.pt"]
    assert len(AuditLog(tmp_path)) == 2


def test_stale_audit_temp_file_of_a_dead_writer_is_removed(tmp_path):
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".audit-00000000.{dead.pid}.abcdef12.tmp"
    stale.write_bytes(b"half")
    assert len(AuditLog(tmp_path)) == 0 and not stale.exists()


# ------------------------------------------------------------ the canary
def _cfg(run_dir):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("mop_rl", overrides=[*TINY, f"run_dir={run_dir}"])


def _run(run_dir):
    from moprl_recipes.mop_rl.main import run

    return run(_cfg(run_dir))


def _learned_state(run_dir):
    from moprl.algorithms.checkpoint import CheckpointDir

    state, _ = CheckpointDir(run_dir / "checkpoints").load_latest()
    return state


def _stored_keys(data: dict, prefix: tuple = ()) -> set:
    out = set()
    for name, val in data.items():
        key = (*prefix, name)
        out |= _stored_keys(val, key) if isinstance(val, dict) else {key[0] if len(key) == 1 else key}
    return out


def test_poisoned_audit_changes_nothing_the_learner_keeps(tmp_path, monkeypatch):
    clean = tmp_path / "clean"
    _run(clean)
    real_pop = SyntheticLabeler.pop_audit

    def poisoned_pop(self):  # the labeler-side canary: the audit's ground truth turns to NaN
        record = real_pop(self)
        return record.apply(lambda x: torch.full_like(x, float("nan")))

    monkeypatch.setattr(SyntheticLabeler, "pop_audit", poisoned_pop)
    poisoned = tmp_path / "poisoned"
    _run(poisoned)

    a, b = _learned_state(clean), _learned_state(poisoned)
    for part in ("reward_model", "dynamics", "rnd"):
        assert a[part], part
        for name, tensor in a[part].items():
            assert torch.equal(tensor, b[part][name]), f"{part}.{name} differs"
    la = PreferenceDataset(clean / "preferences").as_tensordict()
    lb = PreferenceDataset(poisoned / "preferences").as_tensordict()
    assert len(la) == 5 and set(la.keys(include_nested=True)) == set(lb.keys(include_nested=True))
    for key in la.keys(include_nested=True, leaves_only=True):  # the same labels, pairs and metadata
        if key != keys.PREF_TIME:
            assert torch.equal(la[key], lb[key]), key
    # the poison did reach the audit record (so the run read nothing of it) ...
    audit_clean, audit_poisoned = AuditLog(clean / "audit"), AuditLog(poisoned / "audit")
    assert audit_poisoned.align(lb)[keys.TRUE_RETURN].isnan().all()
    # ... and the clean record is the ground truth of the stored (imagined) pairs
    truth = audit_clean.align(la)
    assert torch.allclose(truth[keys.TRUE_RETURN], maze_reward(la[keys.OBS], la[keys.ACTION]).sum(-1), atol=1e-5)
    # the dataset on disk holds no ground-truth key
    for run in (clean, poisoned):
        chunks = sorted((run / "preferences").glob("chunk-*.pt"))
        assert chunks
        for path in chunks:
            stored = _stored_keys(torch.load(path, weights_only=True)["data"])
            assert not stored & set(GROUND_TRUTH_KEYS), (path.name, stored)
            assert keys.OBS in stored and keys.PREF_LABEL in stored


def test_pebble_stores_no_ground_truth_and_audits_every_query(tmp_path):
    from moprl.agents import SACAgent
    from moprl.baselines.pebble import PEBBLE, TanhRewardEnsemble
    from moprl.envs import MazeEnv
    from moprl.preferences import RewardTrainer

    torch.manual_seed(0)

    def make_env(seed=None):
        return MazeEnv(seed=seed, stepping="coarse", horizon=5)

    env = make_env()
    agent = SACAgent(2, env.action_spec_unbatched, num_cells=16, depth=1)
    reward = TanhRewardEnsemble(2, 2, num_cells=16, depth=1)
    ds, log = PreferenceDataset(tmp_path / "preferences"), AuditLog(tmp_path / "audit")
    algo = PEBBLE(make_env, agent, reward, RewardTrainer(reward, epochs=1), SyntheticLabeler(maze_reward),
                  episode_length=5, unsup_episodes=3, random_episodes=1, batch_size=8, segment_len=5,
                  queries_per_feed=2, feed_every=1, max_queries=3, max_reward_epochs=2, reset_updates=2,
                  dataset=ds, audit=log)
    try:
        for _ in range(5):
            algo.train_episode()
    finally:
        algo.close()
    pairs = ds.as_tensordict()
    assert len(pairs) == algo.num_queries == 3
    assert not set(pairs.keys(include_nested=True)) & set(GROUND_TRUTH_KEYS)
    truth = log.align(pairs)
    assert torch.allclose(truth[keys.TRUE_RETURN], maze_reward(pairs[keys.OBS], pairs[keys.ACTION]).sum(-1), atol=1e-5)
