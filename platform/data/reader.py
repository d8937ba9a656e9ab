"""EpisodeDataset: read a simreal LeRobot v3.0 dataset into numpy.

The reader trusts only the episodes index (``meta/episodes/...``): episodes
listed there are complete, anything else on disk is ignored. Every file
problem surfaces as a one-line :class:`~simreal.data.DatasetError` that names
the file.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simreal import constants as C
from simreal.data import _layout as L
from simreal.data._errors import DatasetError, describe_exception
from simreal.data._schema import all_fields, tabular_keys, video_keys
from simreal.data._video import decode_video
from simreal.data.meta import DatasetMeta


class EpisodeDataset:
    """A read-only view of the committed episodes of one dataset. Open with :meth:`open`.

    The view is a snapshot taken at open time; :meth:`refresh` picks up
    episodes committed since (a writer may be appending concurrently).
    """

    def __init__(self, root: Path, info: dict[str, Any]) -> None:
        """Use :meth:`EpisodeDataset.open`."""
        self.root = root
        self.info = info
        """The parsed info.json."""
        self.meta: DatasetMeta = L.meta_from_info(info, root)
        features = info["features"]
        try:
            self.fps = int(info["fps"])
            self.chunks_size = int(info["chunks_size"])
            self.action_dim = int(features[C.KEY_ACTION]["shape"][0])
            self.image_shape: tuple[int, int, int] = tuple(int(x) for x in features[C.KEY_IMAGE]["shape"])  # type: ignore[assignment]
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise DatasetError(root / L.INFO_PATH, f"features lack action / image shapes ({describe_exception(exc)})") from None
        self._fields = all_fields(self.action_dim, self.image_shape)
        self._video_keys = video_keys(self._fields)
        self._tabular = {k: self._fields[k] for k in tabular_keys(self._fields)}
        missing = [k for k in self._fields if k not in features]
        if missing:
            raise DatasetError(root / L.INFO_PATH, f"features lack {missing}; not a simreal episode dataset")
        self.tasks = L.read_tasks(root)
        """Task strings by task_index."""
        self.records: list[L.EpisodeRecord] = []
        """One :class:`EpisodeRecord` per committed episode."""
        self.refresh()

    @classmethod
    def open(cls, root: str | Path) -> EpisodeDataset:
        """Open the dataset at ``root`` (raises :class:`DatasetError` when it is missing or damaged)."""
        root = Path(root)
        return cls(root, L.read_info(root))

    def refresh(self) -> None:
        """Re-read the episodes index to see episodes committed after opening."""
        self.records = L.read_episodes_index(self.root, chunks_size=self.chunks_size, fps=self.fps, video_keys=self._video_keys, stat_keys=list(self._fields))

    # ------------------------------------------------------------------ summary

    @property
    def num_episodes(self) -> int:
        """Committed episodes."""
        return len(self.records)

    @property
    def num_frames(self) -> int:
        """Committed frames over all episodes."""
        return self.records[-1].dataset_to_index if self.records else 0

    def __len__(self) -> int:
        return self.num_episodes

    @property
    def keys(self) -> list[str]:
        """Every per-frame key :meth:`load_episode` returns."""
        return list(self._fields)

    def episode_stats(self) -> dict[str, np.ndarray]:
        """Per-episode summary columns, one entry per episode.

        Keys: ``episode_index`` (int64), ``length`` (int64, frames),
        ``return`` (float64, sum of rewards), ``success`` / ``out_of_area``
        (bool, any frame), ``terminated`` (bool, ended out of area rather than
        truncated), ``seed`` (int64, -1 where unknown).
        """
        r = self.records
        return {
            "episode_index": np.array([x.episode_index for x in r], np.int64),
            "length": np.array([x.length for x in r], np.int64),
            "return": np.array([x.return_ for x in r], np.float64),
            "success": np.array([x.success for x in r], np.bool_),
            "out_of_area": np.array([x.out_of_area for x in r], np.bool_),
            "terminated": np.array([x.terminated for x in r], np.bool_),
            "seed": np.array([-1 if x.seed is None else x.seed for x in r], np.int64),
        }

    def feature_stats(self) -> dict[str, dict[str, Any]]:
        """meta/stats.json: per feature min / max / mean / std / count (images per channel on [0, 1])."""
        path = self.root / L.STATS_PATH
        if not path.is_file():
            raise DatasetError(path, "stats file is missing")
        try:
            return json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DatasetError(path, f"stats.json is not valid JSON ({describe_exception(exc)})") from None

    # ------------------------------------------------------------------ episodes

    def data_path(self, episode_index: int) -> Path:
        """The parquet file that holds an episode's frames (resolved from info.json's template)."""
        rec = self._record(episode_index)
        return self.root / self.info["data_path"].format(chunk_index=rec.chunk_index, file_index=rec.file_index)

    def video_path(self, episode_index: int, video_key: str = C.KEY_IMAGE) -> Path:
        """The mp4 that holds an episode's frames of one camera (resolved from info.json's template)."""
        rec = self._record(episode_index)
        return self.root / self.info["video_path"].format(video_key=video_key, chunk_index=rec.chunk_index, file_index=rec.file_index)

    def _record(self, episode_index: int) -> L.EpisodeRecord:
        if not isinstance(episode_index, (int, np.integer)) or not 0 <= episode_index < self.num_episodes:
            raise IndexError(f"episode_index: expected 0 <= i < {self.num_episodes}, got {episode_index!r}")
        return self.records[int(episode_index)]

    def load_episode(self, episode_index: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Load one committed episode as numpy arrays of shape ``(T, ...)``.

        Images are uint8 ``(T, H, W, 3)`` (the whole mp4 is decoded at once),
        float features float32, flags bool, index columns int64. ``keys``
        restricts the output (skipping the image skips decoding).
        """
        rec = self._record(episode_index)
        wanted = list(self._fields) if keys is None else list(keys)
        unknown = [k for k in wanted if k not in self._fields]
        if unknown:
            raise ValueError(f"keys: unknown {unknown}; expected a subset of {list(self._fields)}")
        out: dict[str, np.ndarray] = {}
        tab = [k for k in wanted if k in self._tabular]
        if tab:
            path = self.data_path(rec.episode_index)
            table = L.read_parquet(path, "data file")
            check = {k: self._tabular[k] for k in dict.fromkeys(tab + [C.KEY_EPISODE_INDEX, C.KEY_FRAME_INDEX])}
            arrays = L.table_to_arrays(table, check, path=path, expected_rows=rec.length)
            if np.any(arrays[C.KEY_EPISODE_INDEX] != rec.episode_index) or np.any(arrays[C.KEY_FRAME_INDEX] != np.arange(rec.length)):
                raise DatasetError(path, f"data file does not hold frames 0..{rec.length - 1} of episode {rec.episode_index}")
            out.update({k: arrays[k] for k in tab})
        for key in self._video_keys:
            if key in wanted:
                out[key] = decode_video(self.video_path(rec.episode_index, key), expected_frames=rec.length, image_shape=self.image_shape)
        return {k: out[k] for k in wanted}

    def iter_episodes(self, indices: Sequence[int] | None = None, keys: Iterable[str] | None = None) -> Iterator[dict[str, np.ndarray]]:
        """Yield episodes one at a time (only one is in memory), in ``indices`` order (default: all)."""
        keys = None if keys is None else list(keys)
        for i in range(self.num_episodes) if indices is None else indices:
            yield self.load_episode(i, keys)

    def load_all(self, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """All committed episodes concatenated along the frame axis: arrays of shape ``(num_frames, ...)``."""
        keys = list(self._fields) if keys is None else list(keys)
        episodes = list(self.iter_episodes(keys=keys))
        if not episodes:
            return {k: np.zeros((0, *self._fields[k].shape), self._fields[k].dtype) for k in keys}
        return {k: np.concatenate([e[k] for e in episodes]) for k in keys}

    def __repr__(self) -> str:
        m = self.meta
        return f"EpisodeDataset({str(self.root)!r}, episodes={self.num_episodes}, frames={self.num_frames}, world={m.world!r}, task={m.task!r}, env_id={m.env_id!r})"
