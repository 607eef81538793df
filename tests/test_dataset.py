"""Tests for moprl.preferences.dataset (PreferenceDataset: persistence, resume, crash safety)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from moprl import keys
from moprl.preferences import dataset as dataset_mod
from moprl.preferences.dataset import SOURCE_CODES, SOURCES, PreferenceDataset

REPO_ROOT = Path(__file__).resolve().parents[1]


def make_pairs(n: int, h: int = 4, d: int = 2, fill: float | None = None, seed: int = 0, cem: bool = True):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 2, h, d, generator=g) if fill is None else torch.full((n, 2, h, d), float(fill))
    data = {
        keys.OBS: obs,
        keys.ACTION: torch.randn(n, 2, h, 1, generator=g),
        keys.PREF_LABEL: torch.randint(0, 3, (n,), generator=g).float() / 2,
        keys.PREF_MASK: torch.rand(n, generator=g) > 0.3,
        keys.MODEL_RETURN: torch.randn(n, 2, generator=g),  # planner-side: allowed (not ground truth)
    }
    if cem:
        data[keys.CEM_ITER] = torch.randint(0, 5, (n, 2), generator=g)
        data[keys.INFO_GAIN] = torch.rand(n, generator=g)
    return TensorDict(data, batch_size=[n])


def test_round_trip_across_reopen(tmp_path):
    ds = PreferenceDataset(tmp_path / "prefs", horizon=4)
    assert len(ds) == 0 and ds.as_tensordict().batch_size == (0,)
    a, b, c = make_pairs(3, seed=1), make_pairs(5, seed=2), make_pairs(2, seed=3)
    t0 = time.time()
    assert ds.append(a, source="synthetic", labeler_id="synthetic") == 0
    assert ds.append(b, source="human", labeler_id="alice") == 1
    assert ds.append(c, source="synthetic", labeler_id="synthetic") == 2
    t1 = time.time()
    assert len(ds) == 10 and ds.num_chunks == 3

    again = PreferenceDataset(tmp_path / "prefs", horizon=4)
    assert len(again) == 10 and again.num_chunks == 3
    assert again.counts() == {"synthetic": 5, "human": 5, "drex": 0}
    assert again.labeler_ids == ["synthetic", "alice"]
    everything = again.as_tensordict()
    expected = torch.cat([a, b, c])
    for key in (keys.OBS, keys.ACTION, keys.PREF_LABEL, keys.PREF_MASK, keys.MODEL_RETURN, keys.CEM_ITER):
        assert torch.equal(everything[key], expected[key]), key
    assert everything[keys.PREF_SOURCE].tolist() == [0] * 3 + [1] * 5 + [0] * 2
    assert everything[keys.PREF_LABELER].tolist() == [0] * 3 + [1] * 5 + [0] * 2
    assert everything[keys.PREF_INDEX].tolist() == list(range(10))  # the position, in append order
    stamps = everything[keys.PREF_TIME]
    assert stamps.dtype == torch.float64 and ((stamps >= t0 - 1) & (stamps <= t1 + 1)).all()
    # the in-memory view equals the reloaded one
    assert torch.equal(ds.as_tensordict()[keys.OBS], everything[keys.OBS])
    # resume appending after reopen
    assert again.append(make_pairs(1, seed=4), source="drex", labeler_id="drex") == 3
    assert PreferenceDataset(tmp_path / "prefs").counts()["drex"] == 1


def test_filter_by_source_and_answered(tmp_path):
    ds = PreferenceDataset(tmp_path)
    syn, drex = make_pairs(6, seed=5), make_pairs(4, seed=6, cem=False)  # D-REX pairs carry no CEM keys
    ds.append(syn, "synthetic", "synthetic")
    ds.append(drex, "drex", "drex")
    only_drex = ds.as_tensordict(sources=["drex"])
    assert only_drex.batch_size == (4,)
    assert torch.equal(only_drex[keys.OBS], drex[keys.OBS])
    assert (only_drex[keys.PREF_SOURCE] == SOURCE_CODES["drex"]).all()
    learned = ds.as_tensordict(sources=["synthetic", "human"])
    assert learned.batch_size == (6,) and keys.CEM_ITER in learned.keys()
    # mixed: the common keys only
    mixed = ds.as_tensordict()
    assert mixed.batch_size == (10,)
    assert keys.CEM_ITER not in mixed.keys() and keys.MODEL_RETURN in mixed.keys()
    # a pair's position is its place among all stored pairs, whatever the filter
    assert only_drex[keys.PREF_INDEX].tolist() == [6, 7, 8, 9]
    assert learned[keys.PREF_INDEX].tolist() == list(range(6))
    answered = ds.as_tensordict(answered_only=True)
    n_ans = int(syn[keys.PREF_MASK].sum() + drex[keys.PREF_MASK].sum())
    assert answered.batch_size == (n_ans,) and answered[keys.PREF_MASK].all()
    assert ds.counts(answered_only=True) == {
        "synthetic": int(syn[keys.PREF_MASK].sum()),
        "human": 0,
        "drex": int(drex[keys.PREF_MASK].sum()),
    }
    empty = ds.as_tensordict(sources=["human"])
    assert empty.batch_size == (0,) and empty[keys.OBS].shape == (0, 2, 4, 2)
    with pytest.raises(ValueError, match="unknown sources"):
        ds.as_tensordict(sources=["robot"])
    assert SOURCES == ("synthetic", "human", "drex")


def test_given_label_times_are_kept(tmp_path):
    pairs = make_pairs(3)
    pairs.set(keys.PREF_TIME, torch.tensor([100.0, 200.0, 300.0], dtype=torch.float64))
    ds = PreferenceDataset(tmp_path)
    ds.append(pairs, "human", "bob")
    assert PreferenceDataset(tmp_path).as_tensordict()[keys.PREF_TIME].tolist() == [100.0, 200.0, 300.0]


def test_refuses_mismatched_shapes_and_bad_input(tmp_path):
    ds = PreferenceDataset(tmp_path, horizon=4)
    ds.append(make_pairs(2), "synthetic", "synthetic")
    with pytest.raises(ValueError, match=keys.OBS):
        ds.append(make_pairs(2, d=3), "synthetic", "synthetic")
    with pytest.raises(ValueError, match="horizon"):
        ds.append(make_pairs(2, h=5), "synthetic", "synthetic")
    with pytest.raises(ValueError, match="source"):
        ds.append(make_pairs(2), "robot", "synthetic")
    with pytest.raises(ValueError, match="labeler_id"):
        ds.append(make_pairs(2), "human", "")
    with pytest.raises(KeyError, match=keys.PREF_MASK):
        ds.append(make_pairs(2).exclude(keys.PREF_MASK), "human", "a")
    bad_label = make_pairs(2)
    bad_label.set(keys.PREF_LABEL, torch.tensor([1.0, 2.0]))
    with pytest.raises(ValueError, match=keys.PREF_LABEL):
        ds.append(bad_label, "human", "a")
    bad_mask = make_pairs(2)
    bad_mask.set(keys.PREF_MASK, torch.ones(2))
    with pytest.raises(ValueError, match=keys.PREF_MASK):
        ds.append(bad_mask, "human", "a")
    with pytest.raises(ValueError, match="horizon"):
        PreferenceDataset(tmp_path, horizon=0)
    with pytest.raises(ValueError, match="horizon"):
        PreferenceDataset(tmp_path, horizon=7)  # stored pairs have H = 4
    # nothing refused was written
    assert len(PreferenceDataset(tmp_path)) == 2


@pytest.mark.parametrize(
    "key", [keys.TRUE_RETURN, keys.PERCEIVED_RETURN, keys.REWARD, keys.NEXT_REWARD, keys.STATE, keys.NEXT_STATE]
)
def test_refuses_pairs_that_carry_ground_truth(tmp_path, key):
    assert key in dataset_mod.GROUND_TRUTH_KEYS
    ds = PreferenceDataset(tmp_path)
    leaky = make_pairs(2)
    leaky.set(key, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="ground-truth"):
        ds.append(leaky, "synthetic", "synthetic")
    assert len(ds) == 0 and not ds.chunk_paths()  # nothing was written
    assert ds.append(leaky.exclude(key), "synthetic", "synthetic") == 0


def test_stored_positions_are_not_stored_again(tmp_path):
    ds = PreferenceDataset(tmp_path / "a")
    ds.append(make_pairs(3), "synthetic", "synthetic")
    read = ds.as_tensordict()  # carries PREF_INDEX, PREF_LABELER, PREF_SOURCE
    other = PreferenceDataset(tmp_path / "b")
    other.append(make_pairs(2, seed=1), "human", "a")
    other.append(read, "synthetic", "synthetic")
    assert other.as_tensordict()[keys.PREF_INDEX].tolist() == [0, 1, 2, 3, 4]


def test_chunks_written_with_ground_truth_are_read_without_it(tmp_path):
    # a chunk of a run from before the rule, when the labeler's returns travelled with the pairs
    legacy = make_pairs(3).to_dict()
    legacy[keys.TRUE_RETURN] = torch.randn(3, 2)
    legacy[keys.PERCEIVED_RETURN] = torch.randn(3, 2)
    legacy[keys.PREF_TIME] = torch.zeros(3, dtype=torch.float64)
    legacy[keys.PREF_SOURCE] = torch.zeros(3, dtype=torch.int64)
    blob = {"format": dataset_mod.FORMAT, "source": "synthetic", "labeler_id": "synthetic", "num_items": 3,
            "created": 0.0, "data": legacy}
    torch.save(blob, tmp_path / "chunk-00000000.pt")
    ds = PreferenceDataset(tmp_path)
    td = ds.as_tensordict()
    assert len(ds) == 3 and keys.OBS in td.keys()
    assert keys.TRUE_RETURN not in td.keys() and keys.PERCEIVED_RETURN not in td.keys()
    assert ds.append(make_pairs(2), "synthetic", "synthetic") == 1  # the run goes on


def test_temp_files_are_ignored(tmp_path):
    ds = PreferenceDataset(tmp_path)
    first = make_pairs(3, seed=9)
    ds.append(first, "synthetic", "synthetic")
    # what a crash mid-write leaves behind: a half-written temporary file
    (tmp_path / ".chunk-00000001.999.deadbeef.tmp").write_bytes(b"PK\x03\x04 half a zip")
    (tmp_path / "notes.txt").write_text("not a chunk")
    again = PreferenceDataset(tmp_path)
    assert len(again) == 3
    assert torch.equal(again.as_tensordict()[keys.OBS], first[keys.OBS])
    assert again.append(make_pairs(1), "human", "a") == 1
    assert len(PreferenceDataset(tmp_path)) == 4


def test_failed_write_leaves_earlier_labels(tmp_path, monkeypatch):
    ds = PreferenceDataset(tmp_path)
    first = make_pairs(3, seed=10)
    ds.append(first, "synthetic", "synthetic")

    real_save = torch.save

    def crashing_save(obj, f, *args, **kwargs):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(dataset_mod.torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        ds.append(make_pairs(2), "synthetic", "synthetic")
    monkeypatch.setattr(dataset_mod.torch, "save", real_save)
    assert len(ds) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chunk-00000000.pt"]  # no stray temp file
    again = PreferenceDataset(tmp_path)
    assert len(again) == 3 and torch.equal(again.as_tensordict()[keys.OBS], first[keys.OBS])


def test_corrupt_published_chunk_is_reported(tmp_path):
    ds = PreferenceDataset(tmp_path)
    ds.append(make_pairs(2), "synthetic", "synthetic")
    (tmp_path / "chunk-00000001.pt").write_bytes(b"garbage")
    with pytest.raises(RuntimeError, match="chunk-00000001.pt"):
        PreferenceDataset(tmp_path)


def test_two_handles_do_not_overwrite_each_other(tmp_path):
    a, b = PreferenceDataset(tmp_path), PreferenceDataset(tmp_path)
    assert a.append(make_pairs(1, fill=1.0), "synthetic", "synthetic") == 0
    assert b.append(make_pairs(1, fill=2.0), "synthetic", "synthetic") == 1  # sees chunk 0 on disk
    assert a.append(make_pairs(1, fill=3.0), "synthetic", "synthetic") == 2
    obs = PreferenceDataset(tmp_path).as_tensordict()[keys.OBS]
    assert obs[:, 0, 0, 0].tolist() == [1.0, 2.0, 3.0]


WRITER = textwrap.dedent(
    """
    import io, os, signal, sys, torch
    from tensordict import TensorDict
    from moprl import keys
    from moprl.preferences import dataset as dataset_mod
    from moprl.preferences.dataset import PreferenceDataset

    directory, n, self_kill_at = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    if self_kill_at >= 0:
        # die by SIGKILL half-way through writing the chunk of the self_kill_at-th append
        real_save, calls = torch.save, [0]

        def dying_save(obj, f, *args, **kwargs):
            if calls[0] == self_kill_at:
                buf = io.BytesIO()
                real_save(obj, buf)
                f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
                f.flush()
                os.fsync(f.fileno())
                os.kill(os.getpid(), signal.SIGKILL)
            calls[0] += 1
            return real_save(obj, f, *args, **kwargs)

        dataset_mod.torch.save = dying_save
    ds = PreferenceDataset(directory)
    i = len(ds) // n
    while True:
        pairs = TensorDict({
            keys.OBS: torch.full((n, 2, 50, 16), float(i)),
            keys.PREF_LABEL: torch.full((n,), float(i % 2)),
            keys.PREF_MASK: torch.ones(n, dtype=torch.bool),
        }, batch_size=[n])
        idx = ds.append(pairs, source="synthetic", labeler_id="writer")
        print(f"WROTE {idx} {i}", flush=True)
        i += 1
    """
)


def test_sigkill_mid_append_loses_nothing(tmp_path):
    """A writer is SIGKILLed twice: at a random moment, then surely mid-write.

    Every chunk it reported written must be there after reopening, with its
    content, and the dataset must load.
    """
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    directory = tmp_path / "prefs"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["OMP_NUM_THREADS"] = "1"
    n = 128  # 128 pairs x 2 x 50 x 16 floats = 1.6 MB a chunk (~20 ms an append)
    reported: dict[int, int] = {}
    # round 0: killed from outside 40 ms after its 3rd report; round 1: kills itself inside its 3rd save
    for delay, self_kill_at in ((0.04, -1), (None, 2)):
        proc = subprocess.Popen(
            [sys.executable, str(script), str(directory), str(n), str(self_kill_at)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            cwd=str(tmp_path),
        )
        try:
            lines = []
            if delay is not None:
                deadline = time.time() + 60
                while len(lines) < 3:
                    line = proc.stdout.readline().decode()
                    if not line:
                        raise AssertionError(f"writer died: {proc.stderr.read().decode()[-2000:]}")
                    lines.append(line)
                    assert time.time() < deadline, "writer too slow"
                time.sleep(delay)
                proc.send_signal(signal.SIGKILL)
            rest, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == -signal.SIGKILL, err.decode()[-2000:]
        round_reports = 0
        for line in lines + rest.decode().splitlines(keepends=True):
            if line.startswith("WROTE ") and line.endswith("\n"):
                _, idx, i = line.split()
                reported[int(idx)] = int(i)
                round_reports += 1
        temp_files = [p.name for p in directory.iterdir() if p.name.endswith(".tmp")]
        if self_kill_at >= 0:
            assert round_reports == self_kill_at
            assert len(temp_files) == 1, temp_files  # the half-written chunk

        ds = PreferenceDataset(directory)  # loads despite the half-written temporary file
        assert not [p.name for p in directory.iterdir() if p.name.endswith(".tmp")]  # cleaned: writer is dead
        td = ds.as_tensordict()
        assert ds.num_chunks >= len(reported)
        assert len(ds) == ds.num_chunks * n
        chunk_ids = [int(p.name[6:14]) for p in ds.chunk_paths()]
        assert chunk_ids == list(range(len(chunk_ids)))  # no gap: nothing lost
        for idx, i in reported.items():
            rows = td[idx * n : (idx + 1) * n]
            assert (rows[keys.OBS] == float(i)).all(), f"chunk {idx} content lost"
            assert (rows[keys.PREF_LABEL] == float(i % 2)).all()
    assert len(reported) >= 3 + 2


def test_stale_temp_file_of_dead_writer_removed_live_kept(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".chunk-00000000.{dead.pid}.abcdef12.tmp"
    live = tmp_path / f".chunk-00000000.{os.getpid()}.abcdef12.tmp"
    stale.write_bytes(b"half")
    live.write_bytes(b"half")
    ds = PreferenceDataset(tmp_path)
    assert len(ds) == 0
    assert not stale.exists() and live.exists()


def test_label_dtype_normalised_and_obs_dtype_checked(tmp_path):
    ds = PreferenceDataset(tmp_path)
    ds.append(make_pairs(2), "synthetic", "synthetic")
    p64 = make_pairs(3, seed=1)
    p64.set(keys.PREF_LABEL, p64[keys.PREF_LABEL].double())
    ds.append(p64, "human", "a")
    td = PreferenceDataset(tmp_path).as_tensordict()
    assert td[keys.PREF_LABEL].dtype == torch.float32 and td.batch_size == (5,)
    with pytest.raises(ValueError, match=keys.OBS):
        ds.append(make_pairs(2).apply(lambda x: x.double() if x.is_floating_point() else x), "human", "a")
    bad_time = make_pairs(2)
    bad_time.set(keys.PREF_TIME, torch.zeros(2, 1))
    with pytest.raises(ValueError, match=keys.PREF_TIME):
        ds.append(bad_time, "human", "a")
