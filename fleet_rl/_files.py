"""Atomic file writes and the lock of a run directory, for every file fleet_rl writes.

Every file is written to a temporary file in the same directory and moved into place with
``os.replace``, so a reader (or a killed run) never sees a half-written file: a write that fails
leaves the previous version of the file, the last finished episode's checkpoint included.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
from pathlib import Path

from fleet_rl.errors import WriteError

__all__ = ["atomic_write_bytes", "atomic_write_text", "file_lock"]

_FULL = (errno.ENOSPC, errno.EDQUOT)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    Raises:
        WriteError: one line, if the disk (or the user's quota) is full: ``path`` is as it was
            before the call, and nothing half-written is left beside it.
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError) and err.errno in _FULL:
            raise WriteError(
                f"cannot write {path}: {os.strerror(err.errno).lower()}; the files written before it, "
                "the last finished episode's checkpoint included, are intact: free some space and run "
                "the same command again to continue"
            ) from None
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def file_lock(path: Path, wait: bool):
    """Hold an exclusive ``flock`` on ``path``'s ``.lock`` file; yields whether it was taken.

    With ``wait=False`` it yields ``False`` at once if another process holds the lock. The lock dies
    with its process, so a killed holder never leaves it stale.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
