"""Dataset write / read throughput in frames per second, printed as a table.

    python benchmarks/data.py                      # 20 episodes x 201 frames, 64x64 images
    python benchmarks/data.py --episodes 5 --presets ultrafast medium

Write covers everything a commit does: video encoding, parquet, fsync, the
episodes index, info.json and stats.json. Read decodes whole episodes
(images included) through ``EpisodeDataset.load_episode``.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro
from rich.console import Console
from rich.table import Table

from simreal import constants as C
from simreal.data import DatasetMeta, DatasetWriter, EpisodeDataset, choose_codec, sample_sequences, synthetic_episode


@dataclass
class Args:
    episodes: int = 20
    """Episodes to write and read."""
    num_steps: int = 200
    """Env steps per episode (frames = num_steps + 1)."""
    presets: list[str] = field(default_factory=lambda: ["ultrafast"])
    """x264 presets to compare (lossless either way; size and speed differ)."""
    batch: int = 32
    """Sequence-sampling batch size B."""
    length: int = 32
    """Sequence-sampling length T."""
    root: Path | None = None
    """Where to write (default: a temp dir, deleted afterwards)."""


def bench_preset(args: Args, preset: str, workdir: Path) -> dict[str, float]:
    codec = choose_codec()
    codec = dataclasses.replace(codec, options={**codec.options, "preset": preset})
    meta = DatasetMeta(world="sim", task="reach", env_id="simreal/Reach-sim-v0", policy="benchmark")
    root = workdir / f"ds-{preset}"
    shutil.rmtree(root, ignore_errors=True)
    episodes = [synthetic_episode(i, args.num_steps) for i in range(args.episodes)]
    frames = sum(len(e[C.KEY_REWARD]) for e in episodes)

    t0 = time.perf_counter()
    with DatasetWriter(root, action_dim=3, meta=meta, codec=codec) as writer:
        for i, ep in enumerate(episodes):
            writer.write_episode(ep, seed=i)
    write_s = time.perf_counter() - t0

    ds = EpisodeDataset.open(root)
    t0 = time.perf_counter()
    loaded = list(ds.iter_episodes())
    read_s = time.perf_counter() - t0
    max_err = max(int(np.abs(a[C.KEY_IMAGE].astype(np.int16) - b[C.KEY_IMAGE]).max()) for a, b in zip(loaded, episodes))

    t0 = time.perf_counter()
    for i in range(ds.num_episodes):
        ds.load_episode(i, keys=[k for k in ds.keys if k != C.KEY_IMAGE])
    read_tab_s = time.perf_counter() - t0

    rng = np.random.default_rng(0)
    n_batches = 20
    t0 = time.perf_counter()
    for _ in range(n_batches):
        sample_sequences(loaded, args.batch, args.length, rng)
    sample_s = time.perf_counter() - t0

    video_bytes = sum(p.stat().st_size for p in (root / "videos").rglob("*.mp4"))
    data_bytes = sum(p.stat().st_size for p in (root / "data").rglob("*.parquet"))
    return {
        "frames": frames,
        "write_fps": frames / write_s,
        "read_fps": frames / read_s,
        "read_tab_fps": frames / read_tab_s,
        "sample_bps": n_batches / sample_s,
        "video_bytes_per_frame": video_bytes / frames,
        "data_bytes_per_frame": data_bytes / frames,
        "max_pixel_error": max_err,
    }


def main(args: Args) -> None:
    console = Console(width=140)
    codec = choose_codec()
    workdir = args.root or Path(tempfile.mkdtemp(prefix="simreal-bench-data-"))
    try:
        rows = {p: bench_preset(args, p, workdir) for p in args.presets}
    finally:
        if args.root is None:
            shutil.rmtree(workdir, ignore_errors=True)
    frames = next(iter(rows.values()))["frames"]
    table = Table(title=f"simreal.data: {args.episodes} episodes x {args.num_steps + 1} frames ({frames} frames), 64x64 RGB, codec {codec.encoder} crf 0")
    columns = ("preset", "write fr/s", "read fr/s", "read fr/s no img", f"sample B{args.batch}xT{args.length} /s", "mp4 B/fr", "parquet B/fr", "max px err")
    for col in columns:
        table.add_column(col, justify="right")
    for preset, r in rows.items():
        table.add_row(
            preset,
            f"{r['write_fps']:,.0f}",
            f"{r['read_fps']:,.0f}",
            f"{r['read_tab_fps']:,.0f}",
            f"{r['sample_bps']:,.1f}",
            f"{r['video_bytes_per_frame']:,.0f}",
            f"{r['data_bytes_per_frame']:,.0f}",
            f"{r['max_pixel_error']}",
        )
    console.print(table)
    console.print("fr/s = frames per second; B/fr = bytes per frame on disk (a raw 64x64x3 frame is 12,288 B); sample = sample_sequences batches per second")


if __name__ == "__main__":
    main(tyro.cli(Args))
