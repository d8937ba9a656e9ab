"""The dataset writer's lock, and the crash-safe writes of ``simreal.fsio`` it uses.

A file written with :func:`atomic_write_bytes` is, after a crash at any
instant, either absent, its old version, or its complete new version; never a
prefix. Leftover temp files carry :data:`TMP_MARKER` in their name so that a
writer reopening the dataset can find and delete them.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from simreal.data._errors import DatasetError
from simreal.fsio import TMP_MARKER, atomic_write_bytes, fsync_dir, is_temp_path, temp_path_for

__all__ = ["LOCK_FILE_NAME", "TMP_MARKER", "WriterLock", "atomic_write_bytes", "fsync_dir", "is_temp_path",
           "temp_path_for"]

LOCK_FILE_NAME = ".simreal-writer.lock"


class WriterLock:
    """An exclusive advisory lock (``flock``) on ``<root>/.simreal-writer.lock``.

    Only one :class:`~simreal.data.DatasetWriter` may append to a dataset at a
    time. The kernel drops the lock when the holder dies, kill -9 included, so
    a crashed writer never blocks the next one.
    """

    def __init__(self, root: Path) -> None:
        self.path = root / LOCK_FILE_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`DatasetError` if another process holds it."""
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise DatasetError(self.path, "dataset is already open for writing by another process") from None
            raise
        self._fd = fd

    def release(self) -> None:
        """Release the lock (idempotent)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
