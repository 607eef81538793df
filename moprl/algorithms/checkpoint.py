"""Crash-safe checkpoint folders.

A checkpoint is a folder ``<root>/ckpt-<step:06d>-<stamp>/`` holding
``state.pt`` (a plain dict of tensors, numbers and strings, loadable with
``weights_only=True``) and one sub-folder per replay buffer (``rb.dumps``).
Every save goes to a fresh, uniquely named folder (saving the same step again
does not touch the earlier one), written under a temporary name and renamed
into place only when complete; then ``<root>/LATEST`` (written by temp file +
``os.replace``) names it. So at every moment some complete checkpoint is
named by ``LATEST``.

Loading falls back: :meth:`CheckpointDir.load_latest` tries the checkpoint
``LATEST`` names, then the others, newest first, and moves each one that does
not load (a cut ``state.pt``, a damaged buffer folder) to ``<root>/damaged/``,
keeping it, with the reason in :attr:`CheckpointDir.skipped`.

Examples:
    >>> import tempfile, torch
    >>> with tempfile.TemporaryDirectory() as d:
    ...     ck = CheckpointDir(d)
    ...     _ = ck.save(3, {"w": torch.ones(2)})
    ...     state, path = ck.load_latest()
    ...     state["w"].tolist(), path.name.startswith("ckpt-000003-")
    ([1.0, 1.0], True)
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from torchrl.data import ReplayBuffer

from moprl.files import fsync_dir

__all__ = ["CheckpointDir", "NoValidCheckpointError", "load_replay_buffer"]

#: what a damaged checkpoint raises when read (torch's zip reader, a cut pickle, a short memmap, bad JSON)
LOAD_ERRORS = (RuntimeError, OSError, EOFError, ValueError, KeyError, IndexError, TypeError,
               pickle.UnpicklingError, zipfile.BadZipFile)


class NoValidCheckpointError(RuntimeError):
    """Checkpoints exist under a folder, but none of them loads."""


def _step_of(path: Path) -> tuple[int, str]:
    """``(step, stamp)`` of ``ckpt-<step>[-<stamp>]`` (older checkpoints have no stamp)."""
    parts = path.name.split("-")
    try:
        return int(parts[1]), "-".join(parts[2:])
    except (IndexError, ValueError):
        return -1, ""


def _saved_capacity(folder: Path) -> int | None:
    """The storage capacity a ``rb.dumps(folder)`` was written with (``None`` if unreadable)."""
    try:
        return int(json.loads((folder / "storage" / "meta.json").read_text())["shape"][0])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None


def load_replay_buffer(folder: str | os.PathLike, rb: ReplayBuffer) -> None:
    """``rb.loads(folder)``, also when ``rb``'s capacity differs from the saved buffer's.

    TorchRL's ``loads`` needs the capacity it was saved with. Run budgets set
    the capacities here (a resumed run with more episodes needs a bigger
    buffer), so on a mismatch the saved rows are read into a buffer of the
    saved capacity and copied into ``rb``, in order.

    Args:
        folder: what ``rb.dumps`` wrote.
        rb: the buffer to fill (its contents are replaced).

    Raises:
        ValueError: the saved rows do not fit in ``rb``.

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> small = TensorDictReplayBuffer(storage=LazyTensorStorage(4))
        >>> _ = small.extend(TensorDict({"x": torch.arange(3.0)}, [3]))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     small.dumps(d)
        ...     big = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
        ...     load_replay_buffer(d, big)
        >>> len(big), big[:3]["x"].tolist()
        (3, [0.0, 1.0, 2.0])
    """
    folder = Path(folder)
    saved, capacity = _saved_capacity(folder), rb.storage.max_size
    if saved is None or saved == capacity:
        rb.loads(folder)
        return
    staging = type(rb)(storage=type(rb.storage)(saved))
    staging.loads(folder)
    n = len(staging)
    if n > capacity:
        raise ValueError(f"the buffer saved in {folder} holds {n} rows, more than this buffer's capacity "
                         f"({capacity}); the run's budget (e.g. train.num_episodes) was lowered since it was saved")
    rb.empty()
    if n:
        rb.extend(staging[:n])


MANIFEST = "manifest.json"


def _digest(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(folder: Path) -> dict[str, Path]:
    return {str(p.relative_to(folder)): p for p in sorted(folder.rglob("*")) if p.is_file() and p.name != MANIFEST}


def _write_manifest(folder: Path) -> None:
    """Size and digest of every file of a checkpoint (a cut memmap loads silently otherwise)."""
    entries = {name: [p.stat().st_size, _digest(p)] for name, p in _files(folder).items()}
    with open(folder / MANIFEST, "w") as f:
        json.dump(entries, f)
        f.flush()
        os.fsync(f.fileno())


def _verify_manifest(folder: Path) -> None:
    """Raises ``OSError`` naming the first file that is missing, cut or changed (checkpoints without a manifest pass)."""
    manifest = folder / MANIFEST
    if not manifest.exists():
        return
    entries = json.loads(manifest.read_text())
    for name, (size, digest) in entries.items():
        p = folder / name
        if not p.is_file():
            raise OSError(f"{name} is missing")
        if p.stat().st_size != size:
            raise OSError(f"{name} holds {p.stat().st_size} bytes, {size} were written")
        if _digest(p) != digest:
            raise OSError(f"{name} changed since it was written")


class CheckpointDir:
    """Writes and finds atomic checkpoint folders under ``root``.

    Args:
        root: the folder that holds the checkpoints.
        keep: how many complete checkpoints to keep (the newest).
    """

    def __init__(self, root: str | os.PathLike, keep: int = 2) -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.root = Path(root)
        self.keep = keep
        #: ``(checkpoint name, reason)`` of each checkpoint the last :meth:`load_latest` skipped
        self.skipped: list[tuple[str, str]] = []

    def save(
        self,
        step: int,
        state: Mapping[str, Any],
        buffers: Mapping[str, ReplayBuffer] | None = None,
    ) -> Path:
        """Writes checkpoint ``step`` and makes it the latest.

        Args:
            step: the checkpoint's index (e.g. the episode count).
            state: what to save (``torch.save``-able with plain containers).
            buffers: replay buffers, each saved with ``dumps`` into its own folder.

        Returns:
            The checkpoint's folder.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        final = self.root / f"ckpt-{step:06d}-{time.time_ns():020d}"
        while final.exists():  # two saves in one clock tick
            final = final.with_name(f"{final.name}0")
        tmp = Path(tempfile.mkdtemp(dir=self.root, prefix=f".tmp-ckpt-{step:06d}-"))
        try:
            with open(tmp / "state.pt", "wb") as f:
                torch.save(dict(state), f)
                f.flush()
                os.fsync(f.fileno())
            for name, rb in (buffers or {}).items():
                rb.dumps(tmp / name)
            _write_manifest(tmp)
            os.replace(tmp, final)
            fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._write_latest(final.name)
        self._prune()
        return final

    def _write_latest(self, name: str) -> None:
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".tmp-latest-")
        with os.fdopen(fd, "w") as f:
            f.write(name + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.root / "LATEST")
        fsync_dir(self.root)

    def _prune(self) -> None:
        named = self.latest()
        for old in self.complete()[self.keep:]:
            if old != named:
                shutil.rmtree(old, ignore_errors=True)
        for stale in self.root.glob(".tmp-*"):
            if stale.is_dir():
                shutil.rmtree(stale, ignore_errors=True)

    def complete(self) -> list[Path]:
        """The checkpoint folders that hold a ``state.pt``, newest first (by step, then save time)."""
        if not self.root.is_dir():
            return []
        return sorted((p for p in self.root.glob("ckpt-*") if p.is_dir() and (p / "state.pt").exists()),
                      key=_step_of, reverse=True)

    def latest(self) -> Path | None:
        """The folder ``LATEST`` names if it is complete, else the newest complete one, or ``None``."""
        marker = self.root / "LATEST"
        if marker.exists():
            path = self.root / marker.read_text().strip()
            if (path / "state.pt").exists():
                return path
        done = self.complete()
        return done[0] if done else None

    def _candidates(self) -> Iterator[Path]:
        first = self.latest()
        if first is not None:
            yield first
        for path in self.complete():
            if path != first:
                yield path

    def load_latest(
        self, check: Callable[[dict[str, Any], Path], None] | None = None, set_aside: bool = False
    ) -> tuple[dict[str, Any], Path] | tuple[None, None]:
        """Loads the newest checkpoint that loads (``weights_only=True``), falling back past damaged ones.

        Args:
            check: also called as ``check(state, path)`` (e.g. to read the buffers); a
                :data:`LOAD_ERRORS` it raises marks the checkpoint as damaged too.
            set_aside: move each damaged checkpoint to ``<root>/damaged/`` (a resume does, so that
                later saves and their pruning never touch it); readers leave the folder as it is.

        Returns:
            ``(state, path)``, or ``(None, None)`` when the folder holds no checkpoint.

        Raises:
            NoValidCheckpointError: checkpoints exist but none loads (each is kept).
        """
        self.skipped: list[tuple[str, str]] = []
        for path in list(self._candidates()):
            try:
                _verify_manifest(path)
                state = torch.load(path / "state.pt", weights_only=True)
                if check is not None:
                    check(state, path)
            except LOAD_ERRORS as err:
                reason = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"[:300]
                self.skipped.append((path.name, reason))
                if set_aside:
                    self._set_aside(path)
                continue
            return state, path
        if self.skipped:
            where = f"each was moved to {self.root / 'damaged'} and kept" if set_aside else "each was kept"
            raise NoValidCheckpointError(
                f"no checkpoint in {self.root} loads ({where}): "
                + "; ".join(f"{name} ({why})" for name, why in self.skipped))
        return None, None

    def _set_aside(self, path: Path) -> None:
        """Moves a damaged checkpoint to ``<root>/damaged/`` (never deletes it)."""
        dest = self.root / "damaged"
        dest.mkdir(exist_ok=True)
        target = dest / path.name
        k = 1
        while target.exists():
            target, k = dest / f"{path.name}.{k}", k + 1
        os.replace(path, target)

    @staticmethod
    def load_buffer(path: Path, name: str, rb: ReplayBuffer) -> bool:
        """Restores ``rb`` from checkpoint ``path`` if it holds ``name``."""
        folder = path / name
        if not folder.exists():
            return False
        load_replay_buffer(folder, rb)
        return True
