"""The persisted, append-only preference dataset.

Every :meth:`PreferenceDataset.append` writes one *chunk file* and returns only
once it is on disk, so a crash never loses a label that was reported written:

1. the chunk is saved (``torch.save`` of a plain dict of tensors, strings and
   numbers) to a temporary file ``.chunk-XXXXXXXX.<pid>.<random>.tmp`` in
   the same directory, flushed and ``fsync``-ed;
2. it is published under its final name ``chunk-XXXXXXXX.pt`` by an atomic
   ``os.link`` (which refuses to overwrite an existing chunk; ``os.replace``
   where links are unsupported), then the directory is ``fsync``-ed.

A crash during step 1 leaves only a temporary file, which is ignored on load
(and never touches earlier chunks; opening the directory deletes it once its
writer process is gone); after step 2 the chunk is complete.
Reopening the directory reloads every chunk in index order (resume). One
writer per directory at a time; readers may open it at any time.

Stored items use the pairs layout of :mod:`moprl.preferences.query`: batch
``[N]``, ``OBS [N, 2, H, *obs_shape]``, ``PREF_LABEL [N]`` (float32: 1 first,
0 second, 0.5 tie) and ``PREF_MASK [N]`` (bool, False = unanswered), plus any
other tensor entries of the appended pairs. Each label also records:

* ``PREF_SOURCE`` ``[N]`` int64: a code into :data:`SOURCES`
  (``0 = "synthetic"``, ``1 = "human"``, ``2 = "drex"``; see :data:`SOURCE_CODES`);
* ``PREF_TIME`` ``[N]`` float64: unix time the label was given (taken from the
  pairs' ``PREF_TIME`` when present, else the time of the append);
* ``PREF_LABELER`` ``[N]`` int64 in :meth:`PreferenceDataset.as_tensordict`:
  an index into :attr:`PreferenceDataset.labeler_ids` (the string is kept in
  each chunk's metadata, as tensors cannot hold strings).
* ``PREF_INDEX`` ``[N]`` int64 in :meth:`PreferenceDataset.as_tensordict`: each
  pair's position in the dataset, in append order (the join key of the audit
  record, :class:`~moprl.preferences.audit.AuditLog`).
* ``QUERY_ID`` ``[N, 2]`` int64, when the pairs carry it (the online loop's
  queries): ``(episode, index)``. A dataset holds each query id once:
  :meth:`PreferenceDataset.append` refuses an id it holds, and
  :meth:`PreferenceDataset.query_ids` lists them, so a label given twice (a
  resumed episode, a second browser tab) is written once.

One process may append from several threads (a labeling page's server thread
beside the training loop): appends and reads hold the dataset's lock.

The dataset holds only what a person could give. :meth:`PreferenceDataset.append`
refuses pairs that carry a ground-truth key (:data:`GROUND_TRUTH_KEYS`: the true
and perceived returns, the env's reward, a pixel env's true state); those
belong in the audit record. Chunks written before this rule are read without
those keys.

Examples:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.preferences.dataset import PreferenceDataset
    >>> pairs = TensorDict({
    ...     keys.OBS: torch.zeros(3, 2, 4, 2),
    ...     keys.PREF_LABEL: torch.tensor([1.0, 0.0, 0.5]),
    ...     keys.PREF_MASK: torch.tensor([True, True, False]),
    ... }, batch_size=[3])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     ds = PreferenceDataset(d, horizon=4)
    ...     _ = ds.append(pairs, source="synthetic", labeler_id="synthetic")
    ...     again = PreferenceDataset(d)  # resume
    ...     len(again), again.counts(), again.as_tensordict(answered_only=True).batch_size
    (3, {'synthetic': 3, 'human': 0, 'drex': 0}, torch.Size([2]))
"""

from __future__ import annotations

import dataclasses
import os
import re
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.utils import unravel_key

from moprl import keys
from moprl.files import fsync_dir, pid_alive
from moprl.preferences.pair_checks import check_pairs

__all__ = ["SOURCES", "SOURCE_CODES", "FORMAT", "GROUND_TRUTH_KEYS", "PreferenceDataset"]

#: The label sources, in code order: ``PREF_SOURCE`` holds the index.
SOURCES: tuple[str, ...] = ("synthetic", "human", "drex")
#: Source name -> the int code stored under ``PREF_SOURCE``.
SOURCE_CODES: dict[str, int] = {name: code for code, name in enumerate(SOURCES)}
#: The chunk file format tag.
FORMAT = "moprl.preference_chunk/1"
#: Keys no stored pair may carry: ground truth that no person gives (see :mod:`moprl.preferences.audit`).
GROUND_TRUTH_KEYS: tuple[NestedKey, ...] = (
    keys.TRUE_RETURN, keys.PERCEIVED_RETURN, keys.REWARD, keys.NEXT_REWARD, keys.STATE, keys.NEXT_STATE)

_CHUNK_RE = re.compile(r"^chunk-(\d{8})\.pt$")
_TEMP_RE = re.compile(r"^\.chunk-\d{8}\.(\d+)\.[0-9a-f]+\.tmp$")


@dataclasses.dataclass
class _Chunk:
    index: int
    source: str
    labeler_id: str
    data: TensorDictBase


class PreferenceDataset:
    """Append-only preference pairs, persisted chunk by chunk (crash-safe).

    Args:
        directory: where the chunk files live (created if missing). Reopening
            the same directory reloads everything written there.
        horizon: if given, every appended pair must have this many steps.
        obs_key: the pairs' observation key.
        action_key: the pairs' action key (its shape is checked when present).
        label_key: the label key.
        mask_key: the answered-mask key.
        source_key: where the source code is stored.
        time_key: where the label time is stored.
        labeler_key: where :meth:`as_tensordict` writes the labeler index.
        index_key: where :meth:`as_tensordict` writes each pair's position.
        ground_truth_keys: keys :meth:`append` refuses (and loading drops).
        query_key: the query-id key (``[N, 2]`` int64; optional in a pair, unique in the dataset).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.preferences.dataset import PreferenceDataset
        >>> def pairs(n):
        ...     return TensorDict({keys.OBS: torch.randn(n, 2, 5, 3), keys.PREF_LABEL: torch.ones(n),
        ...                        keys.PREF_MASK: torch.ones(n, dtype=torch.bool)}, [n])
        >>> with tempfile.TemporaryDirectory() as d:
        ...     ds = PreferenceDataset(d)
        ...     ds.append(pairs(2), source="drex", labeler_id="drex"), ds.append(pairs(3), "human", "alice")
        ...     human = ds.as_tensordict(sources=["human"])
        ...     human.batch_size, human[keys.PREF_SOURCE].tolist(), ds.labeler_ids
        (0, 1)
        (torch.Size([3]), [1, 1, 1], ['drex', 'alice'])
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        horizon: int | None = None,
        obs_key: NestedKey = keys.OBS,
        action_key: NestedKey = keys.ACTION,
        label_key: NestedKey = keys.PREF_LABEL,
        mask_key: NestedKey = keys.PREF_MASK,
        source_key: NestedKey = keys.PREF_SOURCE,
        time_key: NestedKey = keys.PREF_TIME,
        labeler_key: NestedKey = keys.PREF_LABELER,
        index_key: NestedKey = keys.PREF_INDEX,
        ground_truth_keys: Sequence[NestedKey] = GROUND_TRUTH_KEYS,
        query_key: NestedKey = keys.QUERY_ID,
    ) -> None:
        if horizon is not None and (not isinstance(horizon, int) or horizon < 1):
            raise ValueError(f"horizon must be a positive int or None, got {horizon!r}")
        self.directory = Path(directory)
        if self.directory.exists() and not self.directory.is_dir():
            raise ValueError(f"directory {str(self.directory)!r} exists and is not a directory")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.horizon = horizon
        self.obs_key = obs_key
        self.action_key = action_key
        self.label_key = label_key
        self.mask_key = mask_key
        self.source_key = source_key
        self.time_key = time_key
        self.labeler_key = labeler_key
        self.index_key = index_key
        self.ground_truth_keys = tuple(unravel_key(k) for k in ground_truth_keys)
        self.query_key = query_key
        self._chunks: list[_Chunk] = []
        self._query_ids: dict[tuple[int, int], int] = {}
        self._lock = threading.RLock()
        self.remove_stale_temp_files()
        self.reload()

    # ------------------------------------------------------------------ loading
    def chunk_paths(self) -> list[Path]:
        """The published chunk files, in index order (temporary files excluded).

        Returns:
            The paths.
        """
        found = []
        for entry in os.scandir(self.directory):
            m = _CHUNK_RE.match(entry.name)
            if m and entry.is_file():
                found.append((int(m.group(1)), Path(entry.path)))
        return [p for _, p in sorted(found)]

    def remove_stale_temp_files(self) -> list[str]:
        """Deletes temporary files left by writers that died mid-append.

        Only files whose writer process (the pid in the name) is gone are
        removed, so a live writer's file is never touched. They are ignored
        on load in any case; this only frees disk space.

        Returns:
            The names removed.
        """
        removed = []
        for entry in os.scandir(self.directory):
            m = _TEMP_RE.match(entry.name)
            if m and not pid_alive(int(m.group(1))):
                try:
                    os.unlink(entry.path)
                    removed.append(entry.name)
                except OSError:  # pragma: no cover - raced with another cleaner
                    pass
        return removed

    def reload(self) -> None:
        """Re-reads every chunk from disk (what reopening the directory does).

        Raises:
            RuntimeError: if a published chunk cannot be read (disk corruption:
                published chunks are always complete).
        """
        chunks = []
        for path in self.chunk_paths():
            try:
                blob = torch.load(path, weights_only=True, map_location="cpu")
            except Exception as err:  # noqa: BLE001 - re-raised with the file name
                raise RuntimeError(f"cannot read preference chunk {str(path)!r}: {err}") from err
            if not isinstance(blob, dict) or blob.get("format") != FORMAT:
                raise RuntimeError(f"{str(path)!r} is not a {FORMAT} chunk")
            n = int(blob["num_items"])
            data = TensorDict(blob["data"], batch_size=[n])
            data = data.exclude(*self._ground_truth_in(data))  # chunks written before the rule
            index = int(_CHUNK_RE.match(path.name).group(1))
            chunks.append(_Chunk(index, str(blob["source"]), str(blob["labeler_id"]), data))
        query_ids: dict[tuple[int, int], int] = {}
        offset = 0
        for c in chunks:
            for row, qid in enumerate(self._ids_of(c.data)):
                query_ids.setdefault(qid, offset + row)
            offset += c.data.batch_size[0]
        with self._lock:
            self._chunks, self._query_ids = chunks, query_ids
        if self.horizon is not None and chunks:
            stored = chunks[0].data.get(self.obs_key).shape[2]
            if stored != self.horizon:
                raise ValueError(f"horizon={self.horizon} but the stored pairs have H={stored}")

    def _ids_of(self, data: TensorDictBase) -> list[tuple[int, int]]:
        if self.query_key not in data.keys(include_nested=True):
            return []
        return [(int(e), int(i)) for e, i in data.get(self.query_key).tolist()]

    def query_ids(self) -> dict[tuple[int, int], int]:
        """The query ids the dataset holds, each with its pair's position (``PREF_INDEX``).

        Returns:
            ``{(episode, index): position}`` (a copy) for the stored pairs that carry ``QUERY_ID``.
        """
        with self._lock:
            return dict(self._query_ids)

    # ------------------------------------------------------------------ writing
    def _ground_truth_in(self, pairs: TensorDictBase) -> list[NestedKey]:
        names = pairs.keys(include_nested=True)
        return [key for key in self.ground_truth_keys if key in names]

    def _validate(self, pairs: TensorDictBase, source: str, labeler_id: str) -> int:
        return check_pairs(self, pairs, source, labeler_id)

    def append(self, pairs: TensorDictBase, source: str, labeler_id: str) -> int:
        """Persists labelled pairs as a new chunk; returns once it is on disk.

        Args:
            pairs: labelled pairs, batch ``[N]`` with ``OBS [N, 2, H, ...]``,
                ``PREF_LABEL [N]`` (stored as float32) and ``PREF_MASK [N]``
                (bool). Every tensor entry is stored (on CPU). An optional
                ``PREF_TIME [N]`` gives each label's time, else the append's.
                No ground-truth key (:data:`GROUND_TRUTH_KEYS`) is allowed.
            source: ``"synthetic"``, ``"human"`` or ``"drex"``.
            labeler_id: who gave the labels.

        Returns:
            The index of the chunk written (0, 1, 2, ...).

        Raises:
            ValueError: on a malformed batch, an unknown source, pairs that carry
                a ground-truth key, pairs whose observation (or action) shape
                differs from the stored pairs', or a query id the dataset holds.
        """
        with self._lock:
            return self._append(pairs, source, labeler_id)

    def _append(self, pairs: TensorDictBase, source: str, labeler_id: str) -> int:
        n = self._validate(pairs, source, labeler_id)
        data = TensorDict(batch_size=[n])
        for key, val in pairs.items(include_nested=True, leaves_only=True):
            if isinstance(val, torch.Tensor) and key not in (
                self.source_key,
                self.time_key,
                self.labeler_key,
                self.index_key,
            ):
                data.set(key, val.detach().to("cpu").contiguous().clone())
        data.set(self.label_key, data.get(self.label_key).to(torch.float32))
        given = pairs.get(self.time_key) if self.time_key in pairs.keys(include_nested=True) else None
        if given is not None:
            stamp = given.detach().to("cpu", torch.float64).clone()
        else:
            stamp = torch.full((n,), time.time(), dtype=torch.float64)
        data.set(self.time_key, stamp)
        data.set(self.source_key, torch.full((n,), SOURCE_CODES[source], dtype=torch.int64))
        blob = {
            "format": FORMAT,
            "source": source,
            "labeler_id": labeler_id,
            "num_items": n,
            "created": time.time(),
            "data": data.to_dict(),
        }
        index = self._write(blob)
        offset = len(self)
        self._chunks.append(_Chunk(index, source, labeler_id, data))
        for row, qid in enumerate(self._ids_of(data)):
            self._query_ids[qid] = offset + row
        return index

    def _write(self, blob: dict) -> int:
        index = max((c.index for c in self._chunks), default=-1) + 1
        on_disk = self.chunk_paths()
        if on_disk:
            index = max(index, int(_CHUNK_RE.match(on_disk[-1].name).group(1)) + 1)
        tmp = self.directory / f".chunk-{index:08d}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
        try:
            with open(tmp, "wb") as f:
                torch.save(blob, f)
                f.flush()
                os.fsync(f.fileno())
            while True:
                final = self.directory / f"chunk-{index:08d}.pt"
                try:
                    os.link(tmp, final)  # atomic, never overwrites a chunk
                except FileExistsError:
                    index += 1
                    continue
                except OSError:  # pragma: no cover - filesystems without hard links
                    if final.exists():
                        index += 1
                        continue
                    os.replace(tmp, final)
                break
        finally:
            if tmp.exists():
                tmp.unlink()
        fsync_dir(self.directory)
        return index

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        with self._lock:
            return sum(c.data.batch_size[0] for c in self._chunks)

    @property
    def num_chunks(self) -> int:
        """How many chunks (appends) the dataset holds."""
        return len(self._chunks)

    @property
    def labeler_ids(self) -> list[str]:
        """Labeler ids in order of first appearance; ``PREF_LABELER`` indexes this list."""
        seen: list[str] = []
        with self._lock:
            chunks = list(self._chunks)
        for c in chunks:
            if c.labeler_id not in seen:
                seen.append(c.labeler_id)
        return seen

    def counts(self, answered_only: bool = False) -> dict[str, int]:
        """Number of stored labels per source.

        Args:
            answered_only: count only answered pairs (mask True).

        Returns:
            ``{source: count}`` for every source in :data:`SOURCES`.
        """
        out = {s: 0 for s in SOURCES}
        with self._lock:
            chunks = list(self._chunks)
        for c in chunks:
            if answered_only:
                out[c.source] += int(c.data.get(self.mask_key).sum())
            else:
                out[c.source] += c.data.batch_size[0]
        return out

    def as_tensordict(
        self, sources: Sequence[str] | None = None, answered_only: bool = False
    ) -> TensorDictBase:
        """Everything stored (or a filtered part) as one pairs TensorDict.

        Entries are those every selected chunk holds with the same per-pair
        shape and dtype (so pairs from D-REX, which carry no CEM metadata, and
        pairs from the planner concatenate to their common keys).

        Args:
            sources: keep only these sources (``None`` = all), e.g. ``["drex"]``.
            answered_only: keep only answered pairs (mask True).

        Returns:
            A TensorDict with batch ``[K]`` in append order, including
            ``PREF_SOURCE``, ``PREF_TIME``, ``PREF_LABELER`` and ``PREF_INDEX``
            (each pair's position among all the stored pairs).
        """
        with self._lock:
            return self._as_tensordict(sources, answered_only)

    def _as_tensordict(self, sources: Sequence[str] | None, answered_only: bool) -> TensorDictBase:
        if sources is not None:
            if isinstance(sources, str):
                raise ValueError("sources must be a sequence of source names, not a str")
            unknown = [s for s in sources if s not in SOURCE_CODES]
            if unknown:
                raise ValueError(f"unknown sources {unknown}; known: {SOURCES}")
        chunks = [c for c in self._chunks if sources is None or c.source in sources]
        if not chunks:
            if not self._chunks:
                return TensorDict(batch_size=[0])
            chunks = [dataclasses.replace(self._chunks[0], data=self._chunks[0].data[:0])]
        ids = {name: i for i, name in enumerate(self.labeler_ids)}
        starts, offset = {}, 0
        for c in self._chunks:
            starts[c.index], offset = offset, offset + c.data.batch_size[0]
        first = chunks[0].data
        common = []
        for key, val in first.items(include_nested=True, leaves_only=True):
            ok = True
            for c in chunks[1:]:
                if key not in c.data.keys(include_nested=True):
                    ok = False
                    break
                other = c.data.get(key)
                if other.shape[1:] != val.shape[1:] or other.dtype != val.dtype:
                    ok = False
                    break
            if ok:
                common.append(key)
            elif key in (self.obs_key, self.label_key, self.mask_key):
                raise RuntimeError(f"stored chunks disagree on the shape or dtype of {key!r}")
        total = sum(c.data.batch_size[0] for c in chunks)
        out = TensorDict(batch_size=[total])
        for key in common:
            out.set(key, torch.cat([c.data.get(key) for c in chunks], 0))
        out.set(
            self.labeler_key,
            torch.cat(
                [torch.full((c.data.batch_size[0],), ids[c.labeler_id], dtype=torch.int64) for c in chunks]
            ),
        )
        out.set(self.index_key, torch.cat([torch.arange(c.data.batch_size[0]) + starts[c.index] for c in chunks]))
        if answered_only:
            out = out[out.get(self.mask_key)]
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(directory={str(self.directory)!r}, len={len(self)}, chunks={self.num_chunks})"
