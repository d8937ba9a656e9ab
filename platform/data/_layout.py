"""The LeRobot v3.0 on-disk layout: paths, info.json, tasks, episodes index, frame parquet.

::

    <root>/
      meta/info.json                              format, fps, features, path templates, "simreal" block
      meta/stats.json                             per-feature min / max / mean / std / count
      meta/tasks.parquet                          task string -> task_index
      meta/episodes/chunk-000/file-000.parquet    one row per committed episode: THE COMMIT POINT
      data/chunk-{c:03d}/file-{f:03d}.parquet     frames of one episode
      videos/<video_key>/chunk-{c:03d}/file-{f:03d}.mp4

simreal writes one data file and one video per episode: episode ``e`` lives
in chunk ``e // chunks_size`` as file ``e % chunks_size``. That is valid v3
(a file may hold one or more episodes) and makes each commit independent.
Only episodes listed in the episodes index exist; any other file is an
orphan of an interrupted commit.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from simreal.data._errors import DatasetError, describe_exception
from simreal.data._fsio import atomic_write_bytes
from simreal.data._schema import FrameField
from simreal.data._stats import STAT_NAMES, EpisodeStats
from simreal.data.meta import ROBOT_TYPE, DatasetMeta

CODEBASE_VERSION = "v3.0"
DEFAULT_CHUNKS_SIZE = 1000  # files per chunk directory, LeRobot's default
DATA_FILES_SIZE_IN_MB = 100  # LeRobot's size targets; simreal writes one episode per file regardless
VIDEO_FILES_SIZE_IN_MB = 200
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_INDEX_PATH = "meta/episodes/chunk-000/file-000.parquet"
DATA_PATH_TEMPLATE = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH_TEMPLATE = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def chunk_and_file(episode_index: int, chunks_size: int) -> tuple[int, int]:
    """``(chunk_index, file_index)`` of an episode's data and video files."""
    return episode_index // chunks_size, episode_index % chunks_size


def write_json_atomic(path: Path, doc: Any) -> None:
    """Write ``doc`` as indented JSON, atomically."""
    atomic_write_bytes(path, (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode())


def write_parquet_atomic(path: Path, table: pa.Table) -> None:
    """Serialise ``table`` to parquet in memory and write it atomically."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(path, sink.getvalue())


def read_parquet(path: Path, what: str) -> pa.Table:
    """Read a parquet file, turning any failure into a :class:`DatasetError` naming the file."""
    if not path.is_file():
        raise DatasetError(path, f"{what} is missing")
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise DatasetError(path, f"unreadable {what} ({describe_exception(exc)})") from None


# ----------------------------------------------------------------------------- info.json


def build_info(
    *,
    meta: DatasetMeta,
    fps: int,
    fields: Mapping[str, FrameField],
    video_info: Mapping[str, Mapping[str, Any]],
    chunks_size: int,
    total_episodes: int,
    total_frames: int,
) -> dict[str, Any]:
    """The info.json document."""
    features: dict[str, Any] = {}
    for key, f in fields.items():
        entry: dict[str, Any] = {"dtype": f.info_dtype, "shape": f.info_shape, "names": list(f.names) if f.names else None}
        if f.is_video:
            entry["info"] = dict(video_info[key])
        features[key] = entry
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": total_episodes,
        "total_frames": total_frames,
        "total_tasks": 1,
        "chunks_size": chunks_size,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": fps,
        "splits": {"train": f"0:{total_episodes}"},
        "data_path": DATA_PATH_TEMPLATE,
        "video_path": VIDEO_PATH_TEMPLATE,
        "features": features,
        "simreal": meta.to_json(),
    }


REQUIRED_INFO_KEYS = ("codebase_version", "fps", "chunks_size", "data_path", "video_path", "features", "simreal")


def read_info(root: Path) -> dict[str, Any]:
    """Load and sanity-check info.json; every problem is a one-line :class:`DatasetError`."""
    path = root / INFO_PATH
    if not path.is_file():
        raise DatasetError(path, "info.json is missing: not a dataset directory (or never created)")
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(path, f"info.json is not valid JSON ({describe_exception(exc)})") from None
    if not isinstance(info, dict):
        raise DatasetError(path, f"info.json must hold a JSON object, got {type(info).__name__}")
    missing = [k for k in REQUIRED_INFO_KEYS if k not in info]
    if missing:
        raise DatasetError(path, f"info.json lacks keys {missing} (a simreal LeRobot v3.0 dataset has all of {list(REQUIRED_INFO_KEYS)})")
    if info["codebase_version"] != CODEBASE_VERSION:
        raise DatasetError(path, f"codebase_version is {info['codebase_version']!r}, expected {CODEBASE_VERSION!r}")
    return info


def meta_from_info(info: Mapping[str, Any], root: Path) -> DatasetMeta:
    """Parse the ``"simreal"`` block of info.json."""
    try:
        return DatasetMeta.from_json(info["simreal"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(root / INFO_PATH, f"bad 'simreal' block ({describe_exception(exc)})") from None


# ----------------------------------------------------------------------------- tasks.parquet


def write_tasks(root: Path, tasks: Sequence[str]) -> None:
    """Write meta/tasks.parquet: columns ``task_index`` and ``task``.

    The pandas metadata makes ``pandas.read_parquet`` restore ``task`` as the
    index, which is how LeRobot reads the file (``tasks.loc[task].task_index``).
    """
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(list(tasks), pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    write_parquet_atomic(root / TASKS_PATH, table)


def read_tasks(root: Path) -> list[str]:
    """Task strings ordered by task_index."""
    path = root / TASKS_PATH
    table = read_parquet(path, "tasks file")
    if "task" not in table.column_names or "task_index" not in table.column_names:
        raise DatasetError(path, f"tasks file needs columns ['task', 'task_index'], has {table.column_names}")
    pairs = sorted(zip(table.column("task_index").to_pylist(), table.column("task").to_pylist()))
    return [task for _, task in pairs]


# ----------------------------------------------------------------------------- episodes index


@dataclass(frozen=True)
class EpisodeRecord:
    """One row of the episodes index: where an episode's files are, and its summary."""

    episode_index: int
    length: int
    """Number of frames (env steps + 1)."""
    dataset_from_index: int
    """Global ``index`` of the episode's first frame."""
    chunks_size: int
    return_: float
    """Sum of the episode's rewards (frame 0 carries reward 0)."""
    success: bool
    """True when any frame had ``success``."""
    out_of_area: bool
    """True when any frame had ``out_of_area``."""
    terminated: bool
    """True when the last frame is terminal (out of area) rather than truncated."""
    seed: int | None
    """The env reset seed, when known."""
    policy: str
    task: str
    video_keys: tuple[str, ...]
    fps: int
    stats: EpisodeStats = field(default_factory=dict, repr=False, compare=False)

    @property
    def dataset_to_index(self) -> int:
        """Global index one past the episode's last frame."""
        return self.dataset_from_index + self.length

    @property
    def chunk_index(self) -> int:
        """Chunk directory of the episode's data and video files."""
        return chunk_and_file(self.episode_index, self.chunks_size)[0]

    @property
    def file_index(self) -> int:
        """File number of the episode's data and video files within the chunk."""
        return chunk_and_file(self.episode_index, self.chunks_size)[1]


def episodes_index_table(records: Sequence[EpisodeRecord], stat_keys: Sequence[str]) -> pa.Table:
    """The episodes index as a pyarrow table, in LeRobot v3 column names plus simreal's summary columns."""
    i64, f64 = pa.int64(), pa.float64()
    cols: dict[str, pa.Array] = {
        "episode_index": pa.array([r.episode_index for r in records], i64),
        "tasks": pa.array([[r.task] for r in records], pa.list_(pa.string())),
        "length": pa.array([r.length for r in records], i64),
        "data/chunk_index": pa.array([r.chunk_index for r in records], i64),
        "data/file_index": pa.array([r.file_index for r in records], i64),
        "dataset_from_index": pa.array([r.dataset_from_index for r in records], i64),
        "dataset_to_index": pa.array([r.dataset_to_index for r in records], i64),
    }
    video_keys = records[0].video_keys if records else ()
    for key in video_keys:
        cols[f"videos/{key}/chunk_index"] = pa.array([r.chunk_index for r in records], i64)
        cols[f"videos/{key}/file_index"] = pa.array([r.file_index for r in records], i64)
        cols[f"videos/{key}/from_timestamp"] = pa.array([0.0 for _ in records], f64)
        cols[f"videos/{key}/to_timestamp"] = pa.array([r.length / r.fps for r in records], f64)
    cols["meta/episodes/chunk_index"] = pa.array([0 for _ in records], i64)
    cols["meta/episodes/file_index"] = pa.array([0 for _ in records], i64)
    cols["return"] = pa.array([r.return_ for r in records], f64)
    cols["success"] = pa.array([r.success for r in records], pa.bool_())
    cols["out_of_area"] = pa.array([r.out_of_area for r in records], pa.bool_())
    cols["terminated"] = pa.array([r.terminated for r in records], pa.bool_())
    cols["seed"] = pa.array([r.seed for r in records], i64)
    cols["policy"] = pa.array([r.policy for r in records], pa.string())
    for key in stat_keys:
        for name in STAT_NAMES:
            cols[f"stats/{key}/{name}"] = pa.array([r.stats[key][name].tolist() for r in records], pa.list_(f64))
    return pa.table(cols)


def write_episodes_index(root: Path, records: Sequence[EpisodeRecord], stat_keys: Sequence[str]) -> None:
    """Atomically replace the episodes index. This is the commit point of every episode."""
    write_parquet_atomic(root / EPISODES_INDEX_PATH, episodes_index_table(records, stat_keys))


def _list_column_to_rows(column: pa.ChunkedArray, n_rows: int) -> np.ndarray:
    """A list<double> column whose rows all have the same length, as ``(rows, D)`` float64."""
    flat = column.combine_chunks().flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    return flat.reshape(n_rows, -1) if n_rows else flat.reshape(0, 0)


def read_episodes_index(root: Path, *, chunks_size: int, fps: int, video_keys: Sequence[str], stat_keys: Sequence[str]) -> list[EpisodeRecord]:
    """Load the committed episodes; an absent index means a dataset with no episodes yet."""
    path = root / EPISODES_INDEX_PATH
    if not path.exists():
        return []
    table = read_parquet(path, "episodes index")
    required = ["episode_index", "length", "dataset_from_index", "return", "success", "out_of_area", "terminated", "seed", "policy", "tasks"]
    missing = [c for c in required if c not in table.column_names]
    if missing:
        raise DatasetError(path, f"episodes index lacks columns {missing}")
    n = table.num_rows
    cols = {c: table.column(c).to_pylist() for c in required}
    stats_arrays = {
        (key, name): _list_column_to_rows(table.column(f"stats/{key}/{name}"), n)
        for key in stat_keys
        for name in STAT_NAMES
        if f"stats/{key}/{name}" in table.column_names
    }
    records = []
    for i in range(n):
        stats = {key: {name: stats_arrays[(key, name)][i] for name in STAT_NAMES if (key, name) in stats_arrays} for key in stat_keys}
        stats = {k: v for k, v in stats.items() if len(v) == len(STAT_NAMES)}
        records.append(
            EpisodeRecord(
                episode_index=cols["episode_index"][i],
                length=cols["length"][i],
                dataset_from_index=cols["dataset_from_index"][i],
                chunks_size=chunks_size,
                return_=cols["return"][i],
                success=cols["success"][i],
                out_of_area=cols["out_of_area"][i],
                terminated=cols["terminated"][i],
                seed=cols["seed"][i],
                policy=cols["policy"][i],
                task=cols["tasks"][i][0] if cols["tasks"][i] else "",
                video_keys=tuple(video_keys),
                fps=fps,
                stats=stats,
            )
        )
    expected = list(range(n))
    got = [r.episode_index for r in records]
    if got != expected:
        raise DatasetError(path, f"episode_index column must be 0..{n - 1} in order, got {got[:10]}{'...' if n > 10 else ''}")
    for prev, rec in zip(records, records[1:]):
        if rec.dataset_from_index != prev.dataset_to_index:
            raise DatasetError(path, f"episode {rec.episode_index} starts at global index {rec.dataset_from_index}, expected {prev.dataset_to_index}")
    return records


# ----------------------------------------------------------------------------- frame parquet


def frames_table(fields: Mapping[str, FrameField], arrays: Mapping[str, np.ndarray]) -> pa.Table:
    """A per-frame table: scalars as plain columns, vectors as fixed-size lists (what HF datasets writes)."""
    cols: dict[str, pa.Array] = {}
    for key, f in fields.items():
        values = np.ascontiguousarray(arrays[key], dtype=f.dtype)
        if f.shape:
            cols[key] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), int(np.prod(f.shape)))
        else:
            cols[key] = pa.array(values)
    return pa.table(cols)


def table_to_arrays(table: pa.Table, fields: Mapping[str, FrameField], *, path: Path, expected_rows: int) -> dict[str, np.ndarray]:
    """Convert a per-frame table back to numpy, checking columns, row count and widths."""
    missing = [k for k in fields if k not in table.column_names]
    if missing:
        raise DatasetError(path, f"data file lacks columns {missing}")
    if table.num_rows != expected_rows:
        raise DatasetError(path, f"data file has {table.num_rows} rows, the episode index expects {expected_rows}")
    out: dict[str, np.ndarray] = {}
    for key, f in fields.items():
        column = table.column(key).combine_chunks()
        try:
            if f.shape:
                flat = column.flatten().to_numpy(zero_copy_only=False)
                width = int(np.prod(f.shape))
                if flat.size != expected_rows * width:
                    raise DatasetError(path, f"column {key!r} has {flat.size} values, expected {expected_rows} x {width}")
                values = flat.reshape(expected_rows, *f.shape)
            else:
                values = column.to_numpy(zero_copy_only=False)
        except pa.ArrowException as exc:
            raise DatasetError(path, f"column {key!r} is unreadable ({describe_exception(exc)})") from None
        out[key] = np.asarray(values).astype(f.dtype, copy=False)
    return out
