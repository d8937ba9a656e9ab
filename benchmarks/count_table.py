"""The count bonus's cost per update: ``LatentCounts.update`` + ``intrinsic_reward``, printed as a table.

    python benchmarks/count_table.py                          # cpu preset, 1 and 4 tables, one thread
    python benchmarks/count_table.py --presets cpu paper --tables 1 2 4 8

Each row counts one world-model batch of posterior states (B*T) and rewards the imagined states of one
behaviour update (H*B*T) at the preset's sizes, on random features of the agent's own width (the cost does
not depend on their values). Compare the median with the update's time from ``benchmarks/train.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch
import tyro
from rich.console import Console
from rich.table import Table

from simreal.models.agents import make_agent
from simreal.models.config import apply_overrides, get_preset

from _timing import median_seconds  # the benchmarks' shared timer (run as a script, its folder is on sys.path)


@dataclass
class Args:
    presets: list[str] = field(default_factory=lambda: ["cpu"])
    """Presets whose batch, sequence, horizon and feature sizes to use."""
    tables: list[int] = field(default_factory=lambda: [1, 4])
    """``behavior.count_tables`` values to time."""
    repeats: int = 50
    """Timed calls per row (after 10 untimed), alternating between the rows of a preset."""
    threads: int = 1
    """torch threads (the study's runs use 1)."""


def count_and_reward(preset: str, tables: int) -> tuple[dict, Callable[[], None]]:
    """One row's sizes and the call it times: count one batch of posterior states, reward one update's imagined."""
    cfg = apply_overrides(get_preset(preset), ["behavior.count_scale=0.25", f"behavior.count_tables={tables}"])
    torch.manual_seed(0)
    counter = make_agent("daydreaming", cfg, 3).counter
    n_post = cfg.loop.batch_size * cfg.loop.seq_len
    post = torch.randn(n_post, counter.feature_dim)
    imagined = torch.randn(cfg.behavior.imag_horizon, n_post, counter.feature_dim)

    def call() -> None:
        counter.update(post)
        counter.intrinsic_reward(imagined)

    return {"preset": preset, "tables": tables, "features": counter.feature_dim, "counted": n_post,
            "rewarded": imagined.shape[0] * n_post}, call


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    table = Table(title=f"LatentCounts update + bonus, {args.threads} thread(s)")
    for column in ("preset", "tables", "features", "counted states", "rewarded states", "median ms"):
        table.add_column(column, justify="right")
    for preset in args.presets:
        rows, calls = zip(*(count_and_reward(preset, tables) for tables in args.tables))
        # A preset's table counts are timed in alternation, so that they all see the same machine load.
        for r, seconds in zip(rows, median_seconds(calls, args.repeats, warmup=10)):
            table.add_row(r["preset"], str(r["tables"]), str(r["features"]), f"{r['counted']:,}",
                          f"{r['rewarded']:,}", f"{1e3 * seconds:.1f}")
    Console().print(table)


if __name__ == "__main__":
    try:
        main(tyro.cli(Args))
    except ValueError as exc:  # a bad preset or table count: one line naming it, as the configs word it
        raise SystemExit(f"count_table.py: {exc}") from None
