"""Small helpers for crash-safe files, shared by the checkpoints, the preference dataset, the audit
record and the labeling queue.

Examples:
    >>> import os, tempfile
    >>> fsync_dir(tempfile.gettempdir())  # a no-op where directories cannot be opened
    >>> pid_alive(os.getpid())
    True
"""

from __future__ import annotations

import os

__all__ = ["fsync_dir", "pid_alive"]


def fsync_dir(path: str | os.PathLike) -> None:
    """``fsync`` a folder, so that a rename or a new file in it survives a power cut (best effort)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (so a temporary file it names may still be written)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True
