"""The one exception type the dataset layer raises for bad files on disk."""

from __future__ import annotations

from pathlib import Path


class DatasetError(ValueError):
    """A dataset file is missing, truncated, corrupted or inconsistent with the index.

    The message is one line and starts with the offending path, so a user can
    see at once which file to inspect or delete. ``path`` holds that path.
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = " ".join(str(problem).split())  # keep it on one line
        super().__init__(f"{self.path}: {self.problem}")


def describe_exception(exc: BaseException) -> str:
    """Return ``"TypeName: first line of message"`` for embedding in a one-line error."""
    text = str(exc).strip().splitlines()
    first = text[0] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__
