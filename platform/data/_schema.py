"""The per-frame fields of a simreal episode: key, dtype, per-frame shape, names.

One table drives the writer's validation, the parquet schema, info.json's
``features`` block, the statistics and the reader's decoding, so they cannot
drift apart. Keys come from :mod:`simreal.constants`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simreal import constants as C

STATE_DIM = 10  # ee_pos (3) + joint_pos (7)
ACTION_NAMES_XYZ = ("ee_vx", "ee_vy", "ee_vz")  # normalised Cartesian EE velocity, [-1, 1]
XYZ_NAMES = ("x", "y", "z")
IMAGE_NAMES = ("height", "width", "channels")


@dataclass(frozen=True)
class FrameField:
    """One per-frame feature.

    ``shape`` is the shape of a single frame's value, ``()`` for scalars; an
    episode of T frames stores an array of shape ``(T, *shape)``.
    """

    key: str
    dtype: np.dtype
    shape: tuple[int, ...]
    names: tuple[str, ...] | None = None
    allow_nan: bool = False  # NaN is legal data (cube_pos_true where the task has no cube)
    is_video: bool = False

    @property
    def info_dtype(self) -> str:
        """The dtype string that info.json uses ("float32", "bool", "int64", "video")."""
        return "video" if self.is_video else np.dtype(self.dtype).name

    @property
    def info_shape(self) -> list[int]:
        """The shape info.json uses: LeRobot writes scalars as ``[1]``."""
        return list(self.shape) if self.shape else [1]


def recorded_fields(action_dim: int, image_shape: tuple[int, int, int]) -> dict[str, FrameField]:
    """The fields a caller supplies for every frame, keyed by dataset key."""
    f32, b = np.dtype(np.float32), np.dtype(np.bool_)
    fields = [
        FrameField(C.KEY_IMAGE, np.dtype(np.uint8), tuple(image_shape), IMAGE_NAMES, is_video=True),
        FrameField(C.KEY_ACTION, f32, (action_dim,), ACTION_NAMES_XYZ[:action_dim]),
        FrameField(C.KEY_STATE, f32, (STATE_DIM,), C.STATE_NAMES),
        FrameField(C.KEY_REWARD, f32, ()),
        FrameField(C.KEY_IS_FIRST, b, ()),
        FrameField(C.KEY_IS_LAST, b, ()),
        FrameField(C.KEY_IS_TERMINAL, b, ()),
        FrameField(C.KEY_SUCCESS, b, ()),
        FrameField(C.KEY_OUT_OF_AREA, b, ()),
        FrameField(C.KEY_EE_POS_TRUE, f32, (3,), XYZ_NAMES),
        FrameField(C.KEY_CUBE_POS_TRUE, f32, (3,), XYZ_NAMES, allow_nan=True),
        FrameField(C.KEY_GOAL_POS, f32, (3,), XYZ_NAMES),
    ]
    return {f.key: f for f in fields}


def index_fields() -> dict[str, FrameField]:
    """The bookkeeping fields the writer derives (LeRobot's default features)."""
    i64 = np.dtype(np.int64)
    fields = [
        FrameField(C.KEY_TIMESTAMP, np.dtype(np.float32), ()),  # seconds, frame_index / fps
        FrameField(C.KEY_FRAME_INDEX, i64, ()),
        FrameField(C.KEY_EPISODE_INDEX, i64, ()),
        FrameField(C.KEY_INDEX, i64, ()),  # global frame index over the dataset
        FrameField(C.KEY_TASK_INDEX, i64, ()),
    ]
    return {f.key: f for f in fields}


def all_fields(action_dim: int, image_shape: tuple[int, int, int]) -> dict[str, FrameField]:
    """Recorded and bookkeeping fields together, in info.json order."""
    return {**recorded_fields(action_dim, image_shape), **index_fields()}


def video_keys(fields: dict[str, FrameField]) -> list[str]:
    """Keys of the fields stored as video."""
    return [k for k, f in fields.items() if f.is_video]


def tabular_keys(fields: dict[str, FrameField]) -> list[str]:
    """Keys of the fields stored as parquet columns."""
    return [k for k, f in fields.items() if not f.is_video]
