"""The benchmarks' shared timer (benchmarks/train.py and benchmarks/_roofline.py)."""

from __future__ import annotations

import statistics
import time
from typing import Callable


def median_seconds(fns: tuple[Callable[[], object], ...], repeats: int, warmup: int = 2,
                   sync: Callable[[], None] = lambda: None) -> list[float]:
    """Median seconds of each function; repetitions alternate between them so all see the same machine load,
    after ``warmup`` untimed calls of each (the first calls pay for oneDNN primitive creation and allocation).
    ``sync`` waits for queued device work around every timed call (``torch.cuda.synchronize`` on a GPU)."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, fn_times in zip(fns, times):
            sync()
            t = time.perf_counter()
            fn()
            sync()
            fn_times.append(time.perf_counter() - t)
    return [statistics.median(t) for t in times]
