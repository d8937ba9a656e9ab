"""DatasetWriter: append whole episodes to a LeRobot v3.0 dataset, atomically.

Commit protocol for episode ``e`` (see :mod:`simreal.data._layout` for paths):

1. encode the video in memory;
2. write the data parquet and the mp4, each to a temp name in its final
   directory, fsync, ``os.replace`` to its final name, fsync the directory;
3. rewrite the episodes index the same way. **This is the commit point**:
   episode ``e`` exists exactly when it is listed there;
4. rewrite info.json and stats.json (derived from the index, so a crash
   between 3 and 4 only leaves them stale; the next writer repairs them).

A crash anywhere loses at most the episode in progress. Files of an
uncommitted episode are orphans: readers never look at them, and the next
writer to open the dataset deletes them and reuses their numbers.
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from simreal import constants as C
from simreal.data import _layout as L
from simreal.data._errors import DatasetError, describe_exception
from simreal.data._fsio import WriterLock, atomic_write_bytes, is_temp_path, LOCK_FILE_NAME
from simreal.data._schema import FrameField, all_fields, index_fields, recorded_fields, tabular_keys, video_keys
from simreal.data._stats import aggregate_stats, compute_episode_stats, stats_to_json
from simreal.data._video import VideoCodec, choose_codec, encode_video, probe_codec_info
from simreal.data.meta import ROBOT_TYPE, DatasetMeta, first_difference

log = logging.getLogger(__name__)

ACTION_DIMS = (2, 3)  # planar tasks (x/y) and reach (x/y/z)
_CHUNK_DIR_RE = re.compile(r"^chunk-(\d{3,})$")
_DATA_FILE_RE = re.compile(r"^file-(\d{3,})\.parquet$")
_VIDEO_FILE_RE = re.compile(r"^file-(\d{3,})\.mp4$")


def _refuse(root: Path, field_name: str, dataset_value: Any, writer_value: Any) -> ValueError:
    return ValueError(f"cannot append to {root}: {field_name} differs: dataset has {dataset_value!r}, writer has {writer_value!r}")


class DatasetWriter:
    """Writes episodes to ``root``; creates the dataset or appends to an existing one.

    Two ways to write an episode:

    * frame by frame: :meth:`begin_episode`, :meth:`add_frame` per frame,
      :meth:`end_episode` to commit;
    * whole: :meth:`write_episode` with a dict of per-frame arrays.

    Frames follow the convention in :mod:`simreal.constants`: N env steps give
    N + 1 frames, frame 0 is the reset observation with zero action and reward.

    Opening an existing dataset appends to it, after checking that fps,
    action_dim, image_shape, world, task, env_id and gap all match (a
    ``ValueError`` names the first field that differs and both values), and
    after deleting files left over by an interrupted commit. One writer per
    dataset at a time (an advisory lock enforces it). Use as a context
    manager, or call :meth:`close`.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        fps: int = 10,
        action_dim: int,
        image_shape: tuple[int, int, int] = (64, 64, 3),
        meta: DatasetMeta,
        chunks_size: int | None = None,
        codec: VideoCodec | None = None,
    ) -> None:
        """Open ``root`` for writing.

        Args:
            root: dataset directory; created when absent.
            fps: frames per second of the control loop (10 Hz in simreal).
            action_dim: 2 for planar tasks, 3 for reach.
            image_shape: ``(H, W, 3)`` of the camera frames.
            meta: what produced the episodes; checked against the dataset's on append.
            chunks_size: files per chunk directory; None means the dataset's
                value, or LeRobot's default (1000) for a new dataset.
            codec: video encoder; None means the dataset's, or the best
                lossless one available (:func:`simreal.data.choose_codec`).
        """
        if not isinstance(fps, (int, np.integer)) or isinstance(fps, bool) or fps <= 0:
            raise ValueError(f"fps: expected a positive integer, got {fps!r}")
        if action_dim not in ACTION_DIMS:
            raise ValueError(f"action_dim: expected one of {ACTION_DIMS}, got {action_dim!r}")
        image_shape = tuple(int(x) for x in image_shape)
        if len(image_shape) != 3 or image_shape[2] != 3 or min(image_shape) <= 0:
            raise ValueError(f"image_shape: expected (H, W, 3) with H, W > 0, got {image_shape}")
        if chunks_size is not None and chunks_size <= 0:
            raise ValueError(f"chunks_size: expected a positive integer, got {chunks_size!r}")
        if not isinstance(meta, DatasetMeta):
            raise ValueError(f"meta: expected a DatasetMeta, got {type(meta).__name__}")

        self.root = Path(root)
        self.fps = int(fps)
        self.action_dim = int(action_dim)
        self.image_shape: tuple[int, int, int] = image_shape  # type: ignore[assignment]
        self.meta = meta
        self._fields = all_fields(self.action_dim, self.image_shape)
        self._recorded = recorded_fields(self.action_dim, self.image_shape)
        self._video_keys = video_keys(self._fields)
        self._stat_keys = list(self._fields)
        self._current: dict[str, list[np.ndarray]] | None = None
        self._current_seed: int | None = None
        self._writer_policy = meta.policy  # default policy of the episodes this writer adds
        self._current_policy = meta.policy

        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = WriterLock(self.root)
        self._lock.acquire()
        try:
            if (self.root / L.INFO_PATH).exists():
                self._open_existing(chunks_size, codec)
            else:
                self._create(chunks_size, codec)
        except BaseException:
            self._lock.release()
            raise

    # ------------------------------------------------------------------ open / create

    def _create(self, chunks_size: int | None, codec: VideoCodec | None) -> None:
        leftovers = [p.name for p in self.root.iterdir() if p.name not in ("meta", "data", "videos", LOCK_FILE_NAME)]
        if leftovers:
            raise DatasetError(self.root, f"directory holds no meta/info.json but is not empty ({sorted(leftovers)[:5]}); expected an empty or new directory")
        self.chunks_size = chunks_size or L.DEFAULT_CHUNKS_SIZE
        self.codec = codec or choose_codec()
        H, W, _ = self.image_shape
        self._video_info = {k: probe_codec_info(self.codec, self.fps, H, W) for k in self._video_keys}
        self._records: list[L.EpisodeRecord] = []
        self._cleanup_orphans()  # a crash during an earlier creation may have left temp files
        L.write_tasks(self.root, [self.meta.task])
        self._write_info_and_stats()  # info.json last: its presence marks the dataset as created

    def _open_existing(self, chunks_size: int | None, codec: VideoCodec | None) -> None:
        info = L.read_info(self.root)
        old_meta = L.meta_from_info(info, self.root)
        features = info["features"]
        try:
            dataset_action_dim = features[C.KEY_ACTION]["shape"][0]
            dataset_image_shape = tuple(features[C.KEY_IMAGE]["shape"])
            self._video_info = {k: dict(features[k]["info"]) for k in self._video_keys}
        except (KeyError, TypeError, IndexError) as exc:
            raise DatasetError(self.root / L.INFO_PATH, f"features block lacks the action / image entries of a simreal dataset ({describe_exception(exc)})") from None
        checks = [
            ("robot_type", info.get("robot_type"), ROBOT_TYPE),
            ("fps", info["fps"], self.fps),
            ("action_dim", dataset_action_dim, self.action_dim),
            ("image_shape", dataset_image_shape, self.image_shape),
            ("world", old_meta.world, self.meta.world),
            ("task", old_meta.task, self.meta.task),
            ("env_id", old_meta.env_id, self.meta.env_id),
        ]
        if chunks_size is not None:
            checks.append(("chunks_size", info["chunks_size"], chunks_size))
        for name, old, new in checks:
            if old != new:
                raise _refuse(self.root, name, old, new)
        for name in ("gap", "camera"):
            diff = first_difference(getattr(old_meta, name), getattr(self.meta, name), name)
            if diff:
                raise _refuse(self.root, *diff)

        self.chunks_size = int(info["chunks_size"])
        vinfo = self._video_info[C.KEY_IMAGE]
        try:  # append with the encoder settings the dataset was created with
            stored = VideoCodec(
                encoder=str(vinfo["simreal.encoder"]),
                pix_fmt=str(vinfo["simreal.encoder_pix_fmt"]),
                options={str(k): str(v) for k, v in vinfo.get("simreal.encoder_options", {}).items()},
                max_pixel_error=int(vinfo["simreal.max_pixel_error"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise DatasetError(self.root / L.INFO_PATH, f"video info lacks simreal's encoder settings ({describe_exception(exc)})") from None
        if codec is not None and (codec.encoder, codec.pix_fmt) != (stored.encoder, stored.pix_fmt):
            raise _refuse(self.root, "video codec", f"{stored.encoder}/{stored.pix_fmt}", f"{codec.encoder}/{codec.pix_fmt}")
        self.codec = codec or stored
        # The dataset keeps the metadata it was created with (policy, seeds and
        # extra included); each episode row records its own policy and seed.
        self.meta = old_meta
        self._records = L.read_episodes_index(self.root, chunks_size=self.chunks_size, fps=self.fps, video_keys=self._video_keys, stat_keys=self._stat_keys)
        self._check_committed_files_exist()
        self._cleanup_orphans()
        if not (self.root / L.TASKS_PATH).exists():
            L.write_tasks(self.root, [self.meta.task])
        if info.get("total_episodes") != len(self._records) or info.get("total_frames") != self.num_frames:
            log.warning("%s: info.json was stale (crash after a commit); rewriting it from the episodes index", self.root)
            self._write_info_and_stats()

    def _data_path(self, episode_index: int) -> Path:
        c, f = L.chunk_and_file(episode_index, self.chunks_size)
        return self.root / L.DATA_PATH_TEMPLATE.format(chunk_index=c, file_index=f)

    def _video_path(self, key: str, episode_index: int) -> Path:
        c, f = L.chunk_and_file(episode_index, self.chunks_size)
        return self.root / L.VIDEO_PATH_TEMPLATE.format(video_key=key, chunk_index=c, file_index=f)

    def _check_committed_files_exist(self) -> None:
        for rec in self._records:
            paths = [self._data_path(rec.episode_index)] + [self._video_path(k, rec.episode_index) for k in self._video_keys]
            for path in paths:
                if not path.is_file():
                    raise DatasetError(path, f"file of committed episode {rec.episode_index} is missing")

    def _cleanup_orphans(self) -> None:
        """Delete temp files and data/video files of episodes the index does not list."""
        committed = len(self._records)
        removed: list[Path] = []
        scan = [(self.root / "data", _DATA_FILE_RE)] + [(self.root / "videos" / k, _VIDEO_FILE_RE) for k in self._video_keys]
        for base, file_re in scan:
            if not base.is_dir():
                continue
            for chunk_dir in base.iterdir():
                chunk_match = _CHUNK_DIR_RE.match(chunk_dir.name)
                if is_temp_path(chunk_dir) and chunk_dir.is_file():
                    removed.append(chunk_dir)
                if not chunk_match or not chunk_dir.is_dir():
                    continue
                for path in chunk_dir.iterdir():
                    file_match = file_re.match(path.name)
                    if is_temp_path(path):
                        removed.append(path)
                    elif file_match:
                        episode = int(chunk_match.group(1)) * self.chunks_size + int(file_match.group(1))
                        if episode >= committed:
                            removed.append(path)
        meta_dir = self.root / "meta"
        if meta_dir.is_dir():
            removed += [p for p in meta_dir.rglob("*") if p.is_file() and is_temp_path(p)]
        for path in removed:
            path.unlink(missing_ok=True)
        if removed:
            log.warning("%s: removed %d file(s) left by an interrupted write: %s", self.root, len(removed), ", ".join(str(p.relative_to(self.root)) for p in removed[:8]))
        self.removed_orphans = [p.relative_to(self.root) for p in removed]

    # ------------------------------------------------------------------ properties

    @property
    def num_episodes(self) -> int:
        """Committed episodes."""
        return len(self._records)

    @property
    def num_frames(self) -> int:
        """Committed frames over all episodes."""
        return self._records[-1].dataset_to_index if self._records else 0

    @property
    def in_episode(self) -> bool:
        """True between :meth:`begin_episode` and :meth:`end_episode` / :meth:`discard_episode`."""
        return self._current is not None

    # ------------------------------------------------------------------ frame-by-frame API

    def begin_episode(self, seed: int | None = None, policy: str | None = None) -> int:
        """Start buffering a new episode; returns the index it will get when committed.

        ``seed`` is the env reset seed (stored in the episodes index);
        ``policy`` overrides ``meta.policy`` for this episode's row.
        """
        if self._current is not None:
            raise RuntimeError(f"episode {self.num_episodes} is still open: call end_episode() or discard_episode() first")
        if seed is not None and (not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)):
            raise ValueError(f"seed: expected an int or None, got {seed!r}")
        self._current = {k: [] for k in self._recorded}
        self._current_seed = None if seed is None else int(seed)
        self._current_policy = self._writer_policy if policy is None else policy
        return self.num_episodes

    def add_frame(
        self,
        *,
        image: np.ndarray,
        action: np.ndarray,
        state: np.ndarray,
        reward: float,
        is_first: bool,
        is_last: bool,
        is_terminal: bool,
        success: bool,
        out_of_area: bool,
        ee_pos_true: np.ndarray,
        cube_pos_true: np.ndarray,
        goal_pos: np.ndarray,
    ) -> None:
        """Buffer one frame of the open episode (nothing touches disk until :meth:`end_episode`).

        Args:
            image: uint8 ``image_shape`` camera frame.
            action: ``(action_dim,)`` action that led to this frame, normalised [-1, 1]; zeros at frame 0.
            state: ``(10,)`` ee_pos (3, metres) then joint_pos (7, radians).
            reward: reward of the step that led here; 0 at frame 0.
            is_first: True exactly at frame 0.
            is_last: True exactly at the final frame.
            is_terminal: True at the final frame when the episode terminated (not truncated).
            success, out_of_area: the env's ``info`` flags.
            ee_pos_true, cube_pos_true, goal_pos: ``(3,)`` metres, world frame; cube may be NaN.
        """
        if self._current is None:
            raise RuntimeError("add_frame() called outside an episode: call begin_episode() first")
        frame_index = len(self._current[C.KEY_IMAGE])
        if frame_index and bool(self._current[C.KEY_IS_LAST][-1]):
            raise ValueError(f"is_last: frame {frame_index - 1} was the last frame; call end_episode() before adding more")
        values = {
            C.KEY_IMAGE: image,
            C.KEY_ACTION: action,
            C.KEY_STATE: state,
            C.KEY_REWARD: reward,
            C.KEY_IS_FIRST: is_first,
            C.KEY_IS_LAST: is_last,
            C.KEY_IS_TERMINAL: is_terminal,
            C.KEY_SUCCESS: success,
            C.KEY_OUT_OF_AREA: out_of_area,
            C.KEY_EE_POS_TRUE: ee_pos_true,
            C.KEY_CUBE_POS_TRUE: cube_pos_true,
            C.KEY_GOAL_POS: goal_pos,
        }
        checked = {k: _check_value(self._recorded[k], v, self._recorded[k].shape, f"frame {frame_index}") for k, v in values.items()}
        if bool(checked[C.KEY_IS_FIRST]) != (frame_index == 0):
            raise ValueError(f"is_first: frame {frame_index} has is_first={bool(checked[C.KEY_IS_FIRST])}, expected {frame_index == 0} (True exactly at frame 0)")
        for k, v in checked.items():
            self._current[k].append(v)

    def end_episode(self) -> int:
        """Commit the open episode atomically and return its episode index."""
        if self._current is None:
            raise RuntimeError("end_episode() called outside an episode: call begin_episode() first")
        if not self._current[C.KEY_IMAGE]:
            raise ValueError("episode has no frames: add at least the reset frame before end_episode()")
        arrays = {k: np.stack(v) for k, v in self._current.items()}
        seed, policy = self._current_seed, self._current_policy
        episode_index = self._commit(self._validate_episode(arrays), seed, policy)
        self._current = None
        return episode_index

    def discard_episode(self) -> int:
        """Drop the open episode without writing anything; returns the number of frames dropped."""
        n = len(self._current[C.KEY_IMAGE]) if self._current else 0
        self._current = None
        return n

    # ------------------------------------------------------------------ whole-episode API

    def write_episode(self, episode: Mapping[str, np.ndarray], *, seed: int | None = None, policy: str | None = None) -> int:
        """Validate and commit a whole episode given as per-frame arrays; returns its index.

        ``episode`` maps the dataset keys of :mod:`simreal.constants` (image,
        action, state, reward, flags, true positions) to arrays of shape
        ``(T, ...)``. Bookkeeping keys (episode_index, frame_index, index,
        timestamp, task_index) are ignored and recomputed, so the output of
        :meth:`EpisodeDataset.load_episode` can be written back as is.
        """
        if self._current is not None:
            raise RuntimeError(f"episode {self.num_episodes} is open frame by frame: end or discard it before write_episode()")
        unknown = sorted(set(episode) - set(self._recorded) - set(index_fields()))
        if unknown:
            raise ValueError(f"episode: unknown keys {unknown}; expected {sorted(self._recorded)}")
        missing = sorted(set(self._recorded) - set(episode))
        if missing:
            raise ValueError(f"episode: missing keys {missing}")
        if seed is not None and (not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)):
            raise ValueError(f"seed: expected an int or None, got {seed!r}")
        arrays = self._validate_episode({k: episode[k] for k in self._recorded})
        return self._commit(arrays, None if seed is None else int(seed), self._writer_policy if policy is None else policy)

    # ------------------------------------------------------------------ validation and commit

    def _validate_episode(self, arrays: Mapping[str, Any]) -> dict[str, np.ndarray]:
        T = len(np.asarray(arrays[C.KEY_IMAGE]))
        if T < 1:
            raise ValueError(f"{C.KEY_IMAGE}: episode has 0 frames; expected at least the reset frame")
        out = {}
        for key, f in self._recorded.items():
            out[key] = _check_value(f, arrays[key], (T, *f.shape), f"episode of {T} frames")
        first, last, terminal = out[C.KEY_IS_FIRST], out[C.KEY_IS_LAST], out[C.KEY_IS_TERMINAL]
        want_first = np.arange(T) == 0
        want_last = np.arange(T) == T - 1
        if not np.array_equal(first, want_first):
            raise ValueError(f"{C.KEY_IS_FIRST}: expected True exactly at frame 0, got True at frames {np.flatnonzero(first).tolist()}")
        if not np.array_equal(last, want_last):
            raise ValueError(f"{C.KEY_IS_LAST}: expected True exactly at the final frame {T - 1}, got True at frames {np.flatnonzero(last).tolist()}")
        if np.any(terminal & ~last):
            raise ValueError(f"{C.KEY_IS_TERMINAL}: expected only at the final frame {T - 1}, got True at frames {np.flatnonzero(terminal).tolist()}")
        if np.any(out[C.KEY_ACTION][0] != 0) or out[C.KEY_REWARD][0] != 0:
            raise ValueError(
                f"{C.KEY_ACTION}/{C.KEY_REWARD}: frame 0 is the reset frame and must have zero action and reward, "
                f"got action {out[C.KEY_ACTION][0].tolist()} reward {float(out[C.KEY_REWARD][0])}"
            )
        return out

    def _commit(self, arrays: dict[str, np.ndarray], seed: int | None, policy: str) -> int:
        episode_index = self.num_episodes
        from_index = self.num_frames
        T = len(arrays[C.KEY_IMAGE])
        frame_index = np.arange(T, dtype=np.int64)
        arrays = dict(arrays)
        arrays[C.KEY_TIMESTAMP] = (frame_index / self.fps).astype(np.float32)
        arrays[C.KEY_FRAME_INDEX] = frame_index
        arrays[C.KEY_EPISODE_INDEX] = np.full(T, episode_index, np.int64)
        arrays[C.KEY_INDEX] = from_index + frame_index
        arrays[C.KEY_TASK_INDEX] = np.zeros(T, np.int64)

        videos = {k: encode_video(arrays[k], self.fps, self.codec) for k in self._video_keys}
        tab_fields = {k: self._fields[k] for k in tabular_keys(self._fields)}
        L.write_parquet_atomic(self._data_path(episode_index), L.frames_table(tab_fields, arrays))
        for key, data in videos.items():
            atomic_write_bytes(self._video_path(key, episode_index), data)

        record = L.EpisodeRecord(
            episode_index=episode_index,
            length=T,
            dataset_from_index=from_index,
            chunks_size=self.chunks_size,
            return_=float(arrays[C.KEY_REWARD].astype(np.float64).sum()),
            success=bool(arrays[C.KEY_SUCCESS].any()),
            out_of_area=bool(arrays[C.KEY_OUT_OF_AREA].any()),
            terminated=bool(arrays[C.KEY_IS_TERMINAL][-1]),
            seed=seed,
            policy=policy,
            task=self.meta.task,
            video_keys=tuple(self._video_keys),
            fps=self.fps,
            stats=compute_episode_stats(self._fields, arrays),
        )
        self._records.append(record)
        try:
            L.write_episodes_index(self.root, self._records, self._stat_keys)  # commit point
        except BaseException:
            self._records.pop()
            raise
        self._write_info_and_stats()
        return episode_index

    def _write_info_and_stats(self) -> None:
        stats = aggregate_stats(self._fields, [r.stats for r in self._records])
        L.write_json_atomic(self.root / L.STATS_PATH, stats_to_json(self._fields, stats, self.num_frames))
        info = L.build_info(
            meta=self.meta,
            fps=self.fps,
            fields=self._fields,
            video_info=self._video_info,
            chunks_size=self.chunks_size,
            total_episodes=self.num_episodes,
            total_frames=self.num_frames,
        )
        L.write_json_atomic(self.root / L.INFO_PATH, info)

    def set_extra(self, extra: Mapping[str, Any]) -> None:
        """Replace the dataset's free-form ``extra`` metadata (e.g. pairing links added later), atomically."""
        self.meta = dataclasses.replace(self.meta, extra=extra)
        self._write_info_and_stats()

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Release the dataset. An episode still open is discarded, with a logged warning."""
        if self._current is not None:
            n = self.discard_episode()
            log.warning("%s: closing with episode %d open; discarded its %d frame(s)", self.root, self.num_episodes, n)
        self._lock.release()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"DatasetWriter({str(self.root)!r}, episodes={self.num_episodes}, frames={self.num_frames}, task={self.meta.task!r}, world={self.meta.world!r})"


def _check_value(f: FrameField, value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    """Check one field's value (a frame or a stack of frames) against ``shape``; return a copy in the field dtype.

    uint8 images are required as such (no silent rescaling). Bool fields take
    bools or 0/1 integers. Float fields take any real dtype, must be finite
    unless the field allows NaN, and must fit in float32.
    """
    arr = np.asarray(value)
    if arr.shape != shape:
        raise ValueError(f"{f.key}: expected shape {shape}, got {arr.shape} ({where})")
    if f.is_video:
        if arr.dtype != np.uint8:
            raise ValueError(f"{f.key}: expected uint8 pixels, got {arr.dtype} ({where})")
        return arr.copy()  # envs may reuse their buffers; keep our own copy
    if f.dtype == np.bool_:
        if arr.dtype == np.bool_:
            return arr.copy()
        if np.issubdtype(arr.dtype, np.integer) and np.isin(arr, (0, 1)).all():
            return arr.astype(np.bool_)
        raise ValueError(f"{f.key}: expected bool, got {arr.dtype} value(s) {np.unique(arr)[:4].tolist()} ({where})")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)) or arr.dtype == np.bool_:
        raise ValueError(f"{f.key}: expected a real number array, got {arr.dtype} ({where})")
    bad = ~np.isfinite(arr) if not f.allow_nan else np.isinf(arr)
    if bad.any():
        first = np.argwhere(bad)[0].tolist()
        allowed = "finite values or NaN" if f.allow_nan else "finite values"
        raise ValueError(f"{f.key}: value {float(arr[tuple(first)])} at {first} is not allowed; expected {allowed} ({where})")
    out = arr.astype(f.dtype)
    if np.isinf(out[np.isfinite(arr)]).any():
        raise ValueError(f"{f.key}: value overflows float32 (max {np.finfo(np.float32).max:.3g}) ({where})")
    return out
