"""Crash-safe file writes, shared by every layer: temp file in the same directory, fsync, os.replace.

A file written with :func:`atomic_write_bytes` is, after a crash at any instant
(kill -9 included), either absent, its old version, or its complete new
version; never a prefix. Temp files carry :data:`TMP_MARKER` in their name, so
a writer reopening a directory after a crash can find and delete them.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

TMP_MARKER = ".tmp-"  # temp names are ".<final name>.tmp-<pid>-<hex>"


def temp_path_for(path: Path) -> Path:
    """A unique temp-file path next to ``path`` (same directory, so ``os.replace`` is atomic)."""
    path = Path(path)
    return path.with_name(f".{path.name}{TMP_MARKER}{os.getpid()}-{secrets.token_hex(4)}")


def is_temp_path(path: Path) -> bool:
    """True for names made by :func:`temp_path_for`."""
    return path.name.startswith(".") and TMP_MARKER in path.name


def fsync_dir(directory: Path) -> None:
    """Flush a directory's entry table to disk, so a rename inside it survives power loss."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes | memoryview) -> None:
    """Write ``data`` to ``path`` atomically: temp file, fsync, ``os.replace``, fsync the directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))
