"""The audit record: the ground truth behind the labels, kept apart from the learner's data.

A :class:`~moprl.preferences.labelers.SyntheticLabeler` knows the true (and the
perceived, γ-weighted) return of every trajectory it judges. That is useful for
diagnostics (how often a label agrees with the true returns, how noisy the
teacher was) but no person gives it, so it must never reach what the learner
reads: the :class:`~moprl.preferences.dataset.PreferenceDataset` refuses it, and
the labeler hands it over through
:meth:`~moprl.preferences.labelers.Labeler.pop_audit` instead. An
:class:`AuditLog` persists those records in a folder of its own; no training
code reads it.

Each :meth:`AuditLog.append` writes one file ``audit-XXXXXXXX.pt``, named by
the dataset position (``PREF_INDEX``) of its first pair, crash-safely: the
record is saved to a temporary file ``.audit-XXXXXXXX.<pid>.<random>.tmp`` in
the same folder, flushed and ``fsync``-ed, moved into place by ``os.replace``
(so rewriting the same pairs, e.g. after a crash and a resume, replaces the
file whole), then the folder is ``fsync``-ed. Each file is a plain dict of
tensors and numbers, loadable with ``torch.load(path, weights_only=True)``.
Every row carries ``PREF_INDEX``, the join key with
:meth:`PreferenceDataset.as_tensordict <moprl.preferences.dataset.PreferenceDataset.as_tensordict>`;
:meth:`AuditLog.align` does the join.

Examples:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from moprl import keys
    >>> from moprl.preferences.audit import AuditLog
    >>> from moprl.preferences.dataset import PreferenceDataset
    >>> from moprl.preferences.labelers import SyntheticLabeler
    >>> obs = torch.zeros(3, 2, 4, 1)
    >>> obs[:, 0] = torch.tensor([1.0, -1.0, 2.0]).view(3, 1, 1)
    >>> lab = SyntheticLabeler(lambda s, a: s[..., 0])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     ds, audit = PreferenceDataset(f"{d}/preferences"), AuditLog(f"{d}/audit")
    ...     labelled = lab.label(TensorDict({keys.OBS: obs}, [3]))
    ...     _ = audit.append(lab.pop_audit(), first_index=len(ds))
    ...     _ = ds.append(labelled, lab.source, lab.labeler_id)
    ...     pairs = ds.as_tensordict(answered_only=True)
    ...     truth = audit.align(pairs)
    ...     pairs[keys.PREF_LABEL].tolist(), truth[keys.TRUE_RETURN][:, 0].tolist()
    ([1.0, 0.0, 1.0], [4.0, -4.0, 8.0])
"""

from __future__ import annotations

import os
import re
import time
import uuid
from pathlib import Path

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from moprl import keys
from moprl.files import fsync_dir, pid_alive

__all__ = ["AUDIT_FORMAT", "AuditLog"]

#: The audit file format tag.
AUDIT_FORMAT = "moprl.audit_chunk/1"

_FILE_RE = re.compile(r"^audit-(\d{8})\.pt$")
_TEMP_RE = re.compile(r"^\.audit-\d{8}\.(\d+)\.[0-9a-f]+\.tmp$")


class AuditLog:
    """Ground-truth diagnostics of labelled pairs, persisted file by file (crash-safe).

    Args:
        directory: where the audit files live (created if missing); keep it
            out of the preference dataset's folder.
        index_key: the dataset-position key (the join key with the dataset).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from moprl import keys
        >>> from moprl.preferences.audit import AuditLog
        >>> with tempfile.TemporaryDirectory() as d:
        ...     log = AuditLog(d)
        ...     log.append(TensorDict({keys.TRUE_RETURN: torch.ones(2, 2)}, [2]), first_index=0)
        ...     log.append(TensorDict({keys.TRUE_RETURN: torch.zeros(3, 2)}, [3]))  # goes on after the last row
        ...     len(AuditLog(d)), AuditLog(d).as_tensordict()[keys.PREF_INDEX].tolist()
        0
        2
        (5, [0, 1, 2, 3, 4])
    """

    def __init__(self, directory: str | os.PathLike, index_key: NestedKey = keys.PREF_INDEX) -> None:
        self.directory = Path(directory)
        if self.directory.exists() and not self.directory.is_dir():
            raise ValueError(f"directory {str(self.directory)!r} exists and is not a directory")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.index_key = index_key
        for entry in os.scandir(self.directory):  # temporary files of writers that died mid-append
            m = _TEMP_RE.match(entry.name)
            if m and not pid_alive(int(m.group(1))):
                try:
                    os.unlink(entry.path)
                except OSError:  # pragma: no cover - raced with another cleaner
                    pass

    def paths(self) -> list[Path]:
        """The published audit files, in order of their first pair (temporary files excluded).

        Returns:
            The paths.
        """
        found = []
        for entry in os.scandir(self.directory):
            m = _FILE_RE.match(entry.name)
            if m and entry.is_file():
                found.append((int(m.group(1)), Path(entry.path)))
        return [p for _, p in sorted(found)]

    def _load(self, path: Path) -> TensorDict:
        try:
            blob = torch.load(path, weights_only=True, map_location="cpu")
        except Exception as err:  # noqa: BLE001 - re-raised with the file name
            raise RuntimeError(f"cannot read audit file {str(path)!r}: {err}") from err
        if not isinstance(blob, dict) or blob.get("format") != AUDIT_FORMAT:
            raise RuntimeError(f"{str(path)!r} is not a {AUDIT_FORMAT} file")
        return TensorDict(blob["data"], batch_size=[int(blob["num_items"])])

    def _next_index(self) -> int:
        paths = self.paths()
        if not paths:
            return 0
        last = self._load(paths[-1]).get(self.index_key)
        return int(last.max()) + 1 if last.numel() else int(_FILE_RE.match(paths[-1].name).group(1))

    def append(self, record: TensorDictBase, first_index: int | None = None) -> int | None:
        """Persists one audit record; returns once it is on disk.

        Args:
            record: batch ``[N]``, one row per labelled pair in the order they
                were labelled (e.g. :meth:`SyntheticLabeler.pop_audit
                <moprl.preferences.labelers.SyntheticLabeler.pop_audit>`). Every
                tensor entry is stored (on CPU).
            first_index: the dataset position (``PREF_INDEX``) of the first pair,
                e.g. ``len(dataset)`` just before the pairs are appended; the rows
                get ``first_index, first_index + 1, ...``. ``None``: right after
                the last row written here.

        Returns:
            ``first_index``, or ``None`` when the record is empty (nothing written).

        Raises:
            ValueError: if ``record`` is not a TensorDict with batch ``[N]``, or
                ``first_index`` is not an int >= 0.
        """
        if not isinstance(record, TensorDictBase) or record.batch_dims != 1:
            raise ValueError(f"record must be a TensorDict with batch [N], got {type(record).__name__}")
        if first_index is None:
            first_index = self._next_index()
        if not isinstance(first_index, int) or isinstance(first_index, bool) or first_index < 0:
            raise ValueError(f"first_index must be an int >= 0 or None, got {first_index!r}")
        n = record.batch_size[0]
        if n == 0:
            return None
        data = TensorDict(batch_size=[n])
        for key, val in record.items(include_nested=True, leaves_only=True):
            if isinstance(val, torch.Tensor):
                data.set(key, val.detach().to("cpu").contiguous().clone())
        data.set(self.index_key, torch.arange(first_index, first_index + n, dtype=torch.int64))
        blob = {"format": AUDIT_FORMAT, "first_index": first_index, "num_items": n, "created": time.time(),
                "data": data.to_dict()}
        final = self.directory / f"audit-{first_index:08d}.pt"
        tmp = self.directory / f".audit-{first_index:08d}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
        try:
            with open(tmp, "wb") as f:
                torch.save(blob, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                tmp.unlink()
        fsync_dir(self.directory)
        return first_index

    def __len__(self) -> int:
        return sum(self._load(p).batch_size[0] for p in self.paths())

    def as_tensordict(self) -> TensorDictBase:
        """Every stored row, files in order of their first pair.

        Returns:
            A TensorDict with batch ``[K]`` (``[0]`` when empty), including
            ``PREF_INDEX``; entries are those every file holds.
        """
        parts = [self._load(p) for p in self.paths()]
        if not parts:
            return TensorDict({self.index_key: torch.zeros(0, dtype=torch.int64)}, batch_size=[0])
        common = [k for k in parts[0].keys(include_nested=True, leaves_only=True)
                  if all(k in p.keys(include_nested=True) for p in parts[1:])]
        return torch.cat([p.select(*common) for p in parts], 0)

    def align(self, pairs: TensorDictBase) -> TensorDictBase:
        """The audit rows of the given dataset pairs, in their order.

        Args:
            pairs: pairs read from the dataset (with ``PREF_INDEX``, e.g.
                :meth:`PreferenceDataset.as_tensordict
                <moprl.preferences.dataset.PreferenceDataset.as_tensordict>`,
                filtered as you like).

        Returns:
            A TensorDict with the pairs' batch ``[K]``: the audit entries of
            each pair, NaN (floats) or -1 (others) for a pair with no audit row
            (e.g. a D-REX or human pair), and ``PREF_INDEX`` (-1 where no row).
            Where rows were rewritten, the later file's row counts.
        """
        if self.index_key not in pairs.keys(include_nested=True):
            raise KeyError(f"pairs lack the dataset-position key {self.index_key!r} (read them from the dataset)")
        want = pairs.get(self.index_key).to(torch.int64)
        stored = self.as_tensordict()
        have = stored.get(self.index_key)
        size = max(int(want.max()) if want.numel() else -1, int(have.max()) if have.numel() else -1) + 1
        row_of = torch.full((size,), -1, dtype=torch.int64)
        for row, index in enumerate(have.tolist()):  # in file order: a later file's row wins
            row_of[index] = row
        rows = row_of[want]
        found = rows >= 0
        out = TensorDict(batch_size=pairs.batch_size)
        for key, val in stored.items(include_nested=True, leaves_only=True):
            fill = float("nan") if val.is_floating_point() else (False if val.dtype == torch.bool else -1)
            col = torch.full((len(rows), *val.shape[1:]), fill, dtype=val.dtype)
            col[found] = val[rows[found]]
            out.set(key, col)
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(directory={str(self.directory)!r}, files={len(self.paths())})"
