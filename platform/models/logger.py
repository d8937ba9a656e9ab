"""Metrics to TensorBoard (``run_dir/tb``) and JSON lines (``run_dir/metrics.jsonl``); the rich progress bar."""

from __future__ import annotations

import contextlib
import json
import math
import time
from pathlib import Path
from typing import Any, Iterator

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class MetricsLogger:
    """Appends ``{"step": env_steps, "updates": n, "time_s": t, key: value, ...}`` lines; mirrors them to TensorBoard."""

    def __init__(self, run_dir: Path, tensorboard: bool = True):
        self.path = Path(run_dir) / "metrics.jsonl"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")
        self._writer: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(Path(run_dir) / "tb"))

    def log(self, metrics: dict[str, float], step: int, updates: int) -> None:
        clean = {k: float(v) for k, v in metrics.items()}
        record = {"step": int(step), "updates": int(updates), "time_s": time.time(),
                  **{k: (v if math.isfinite(v) else None) for k, v in clean.items()}}
        self._file.write(json.dumps(record) + "\n")
        if self._writer is not None:
            for k, v in clean.items():
                self._writer.add_scalar(k, v, int(step))

    def flush(self) -> None:
        self._file.flush()
        if self._writer is not None:
            self._writer.flush()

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
