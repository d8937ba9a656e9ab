"""Metrics to TensorBoard (``run_dir/tb``) and JSON lines (``run_dir/metrics.jsonl``); the rich progress bar."""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Iterator

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


METRICS_FILE = "metrics.jsonl"


def truncate_metrics(run_dir: Path, size_bytes: int) -> int:
    """Cut ``run_dir/metrics.jsonl`` back to its first ``size_bytes`` bytes, its length when the checkpoint a run
    resumes from was written: the rows logged after that checkpoint (the resumed run logs those steps again) and any
    line a kill -9 cut short go. Returns the bytes dropped; negative where the file is shorter than that (cut or
    replaced since: it is then left as it is, and the caller says so)."""
    path = Path(run_dir) / METRICS_FILE
    extra = (path.stat().st_size if path.exists() else 0) - size_bytes
    if extra > 0:
        os.truncate(path, size_bytes)
    return extra


class MetricsLogger:
    """Appends ``{"step": env_steps, "updates": n, "time_s": t, key: value, ...}`` lines; mirrors them to TensorBoard.

    ``purge_step``: a resumed run passes the first env step after its checkpoint, so TensorBoard hides the events
    the killed run logged past that checkpoint (the JSONL side is cut by :func:`truncate_metrics`)."""

    def __init__(self, run_dir: Path, tensorboard: bool = True, purge_step: int | None = None):
        self.path = Path(run_dir) / METRICS_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")
        self._writer: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(Path(run_dir) / "tb"), purge_step=purge_step)

    def log(self, metrics: dict[str, float], step: int, updates: int) -> None:
        clean = {k: float(v) for k, v in metrics.items()}
        record = {"step": int(step), "updates": int(updates), "time_s": time.time(),
                  **{k: (v if math.isfinite(v) else None) for k, v in clean.items()}}
        self._file.write(json.dumps(record) + "\n")
        if self._writer is not None:
            for k, v in clean.items():
                self._writer.add_scalar(k, v, int(step))

    def flush(self) -> int:
        """Hand everything logged so far to the OS (it survives a kill -9); returns the JSONL file's length."""
        self._file.flush()
        if self._writer is not None:
            self._writer.flush()
        return os.fstat(self._file.fileno()).st_size

    def close(self) -> None:
        self.flush()
        self._file.close()
        if self._writer is not None:
            self._writer.close()


@contextlib.contextmanager
def make_progress(enabled: bool = True) -> Iterator[Progress]:
    """A rich progress bar (description, bar, m/n, elapsed); ``enabled=False`` renders nothing."""
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        disable=not enabled)
    with progress:
        yield progress
