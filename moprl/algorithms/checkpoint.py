"""Crash-safe checkpoint folders.

A checkpoint is a folder ``<root>/ckpt-<step:06d>/`` holding ``state.pt`` (a
plain dict of tensors, numbers and strings, loadable with
``weights_only=True``) and one sub-folder per replay buffer (``rb.dumps``).
It is written under a temporary name and renamed into place only when
complete; then ``<root>/LATEST`` (written by temp file + ``os.replace``)
names it. A crash at any moment leaves the previous checkpoint intact and
named by ``LATEST``.

Examples:
    >>> import tempfile, torch
    >>> with tempfile.TemporaryDirectory() as d:
    ...     ck = CheckpointDir(d)
    ...     _ = ck.save(3, {"w": torch.ones(2)})
    ...     state, path = ck.load_latest()
    ...     state["w"].tolist(), path.name
    ([1.0, 1.0], 'ckpt-000003')
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torchrl.data import ReplayBuffer

__all__ = ["CheckpointDir", "load_replay_buffer"]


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


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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
        final = self.root / f"ckpt-{step:06d}"
        tmp = Path(tempfile.mkdtemp(dir=self.root, prefix=f".tmp-ckpt-{step:06d}-"))
        try:
            with open(tmp / "state.pt", "wb") as f:
                torch.save(dict(state), f)
                f.flush()
                os.fsync(f.fileno())
            for name, rb in (buffers or {}).items():
                rb.dumps(tmp / name)
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
            _fsync_dir(self.root)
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
        _fsync_dir(self.root)

    def _prune(self) -> None:
        done = sorted(p for p in self.root.glob("ckpt-*") if p.is_dir())
        for old in done[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)
        for stale in self.root.glob(".tmp-*"):
            if stale.is_dir():
                shutil.rmtree(stale, ignore_errors=True)

    def latest(self) -> Path | None:
        """The folder of the latest complete checkpoint, or ``None``."""
        marker = self.root / "LATEST"
        if not marker.exists():
            return None
        path = self.root / marker.read_text().strip()
        return path if (path / "state.pt").exists() else None

    def load_latest(self) -> tuple[dict[str, Any], Path] | tuple[None, None]:
        """Loads the latest checkpoint's state (``weights_only=True``)."""
        path = self.latest()
        if path is None:
            return None, None
        return torch.load(path / "state.pt", weights_only=True), path

    @staticmethod
    def load_buffer(path: Path, name: str, rb: ReplayBuffer) -> bool:
        """Restores ``rb`` from checkpoint ``path`` if it holds ``name``."""
        folder = path / name
        if not folder.exists():
            return False
        load_replay_buffer(folder, rb)
        return True
