"""What the dashboard shows of one episode: its tracks, derived series, sim/real divergence and camera image.

Pure numpy, no viser: the panels, plots and scene only read an
:class:`EpisodeView`. Frames follow :mod:`simreal.constants` (frame 0 is the
reset observation; frame t holds the observation after env step t, the
action that led to it and its reward).

A *track* is one recorded episode. An ordinary episode has one track; a
sim/real pair has two, reality (drawn solid) and sim (drawn as a ghost),
and episode ``i`` of one is paired with episode ``i`` of the other. The two
may differ in length (one can leave the area earlier); the timeline covers
the longer one and each track holds its last frame after it ends.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from simreal import constants as C
from simreal.tasks import TaskSpec

from simreal.dashboard._catalog import Catalog

IMAGE_DIFF_GAIN = 4.0
"""The |sim - real| tile shows the per-pixel mean absolute difference times this gain (so small gaps are visible)."""


@dataclasses.dataclass(frozen=True)
class Track:
    """One recorded episode's arrays, shape ``(T, ...)``, as :meth:`EpisodeDataset.load_episode` returns them."""

    name: str
    """``"episode"`` for an unpaired episode, else ``"real"`` or ``"sim"``."""
    arrays: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        """Frames (env steps + 1)."""
        return int(len(self.arrays[C.KEY_REWARD]))

    def clamp(self, t: int) -> int:
        """The frame of this track shown at timeline frame ``t`` (its last frame once it has ended)."""
        return int(min(max(t, 0), self.length - 1))

    def joint_pos(self, t: int) -> np.ndarray:
        """Arm joint angles (7,) in radians at frame ``t``: ``observation.state[3:10]``."""
        return np.asarray(self.arrays[C.KEY_STATE][self.clamp(t), 3:10], np.float64)

    def ee_pos(self, t: int) -> np.ndarray:
        """The engine's EE position (3,) in metres at frame ``t`` (``ee_pos_true``)."""
        return np.asarray(self.arrays[C.KEY_EE_POS_TRUE][self.clamp(t)], np.float64)

    def ee_trail(self, t: int) -> np.ndarray:
        """EE positions (n, 3) from frame 0 up to and including frame ``t``, non-finite rows dropped."""
        pts = np.asarray(self.arrays[C.KEY_EE_POS_TRUE][: self.clamp(t) + 1], np.float64)
        return pts[np.all(np.isfinite(pts), axis=1)]

    def cube_pos(self, t: int) -> np.ndarray | None:
        """Cube centre (3,) at frame ``t``, or None where the task has no cube (NaN in the data)."""
        p = np.asarray(self.arrays[C.KEY_CUBE_POS_TRUE][self.clamp(t)], np.float64)
        return p if np.all(np.isfinite(p)) else None

    def goal_pos(self, t: int) -> np.ndarray | None:
        """Goal (3,) at frame ``t``, or None when not finite."""
        p = np.asarray(self.arrays[C.KEY_GOAL_POS][self.clamp(t)], np.float64)
        return p if np.all(np.isfinite(p)) else None

    def image(self, t: int) -> np.ndarray:
        """The camera frame, uint8 ``(H, W, 3)``."""
        return self.arrays[C.KEY_IMAGE][self.clamp(t)]

    # -- per-frame series (length T) ----------------------------------------------------------

    def reward(self) -> np.ndarray:
        return np.asarray(self.arrays[C.KEY_REWARD], np.float64)

    def return_to_date(self) -> np.ndarray:
        """Sum of rewards up to and including each frame."""
        return np.cumsum(self.reward())

    def ee_goal_mm(self) -> np.ndarray:
        """EE-goal distance per frame, millimetres."""
        d = self.arrays[C.KEY_EE_POS_TRUE].astype(np.float64) - self.arrays[C.KEY_GOAL_POS].astype(np.float64)
        return 1000.0 * np.linalg.norm(d, axis=1)

    def cube_goal_mm(self) -> np.ndarray:
        """Cube-goal distance per frame, millimetres (NaN where there is no cube)."""
        d = self.arrays[C.KEY_CUBE_POS_TRUE].astype(np.float64) - self.arrays[C.KEY_GOAL_POS].astype(np.float64)
        return 1000.0 * np.linalg.norm(d, axis=1)

    def actions(self) -> np.ndarray:
        """Normalised actions ``(T, action_dim)``; row t is the action that led to frame t."""
        return np.asarray(self.arrays[C.KEY_ACTION], np.float64)


@dataclasses.dataclass(frozen=True)
class Divergence:
    """Per-frame sim vs reality divergence of a pair, length = the view's frame count (NaN past the shorter track)."""

    ee_mm: np.ndarray
    """|ee_pos_true(sim) - ee_pos_true(real)| in millimetres."""
    cube_mm: np.ndarray
    """|cube_pos_true(sim) - cube_pos_true(real)| in millimetres (NaN where there is no cube)."""
    image_mad: np.ndarray
    """Mean absolute difference of the two camera images, in 0..255 grey levels."""


def pair_divergence(sim: Track, real: Track, num_frames: int) -> Divergence:
    """Divergence of two tracks over their common frames, NaN-padded to ``num_frames``."""
    n = min(sim.length, real.length)

    def pad(x: np.ndarray) -> np.ndarray:
        out = np.full(num_frames, np.nan)
        out[:n] = x[:n]
        return out

    def dist_mm(key: str) -> np.ndarray:
        d = sim.arrays[key][:n].astype(np.float64) - real.arrays[key][:n].astype(np.float64)
        return 1000.0 * np.linalg.norm(d, axis=1)

    a, b = sim.arrays[C.KEY_IMAGE][:n], real.arrays[C.KEY_IMAGE][:n]
    if a.shape == b.shape:
        mad = np.abs(a.astype(np.int16) - b.astype(np.int16)).mean(axis=(1, 2, 3))
    else:  # cameras of different resolution: no pixel-wise comparison
        mad = np.full(n, np.nan)
    return Divergence(ee_mm=pad(dist_mm(C.KEY_EE_POS_TRUE)), cube_mm=pad(dist_mm(C.KEY_CUBE_POS_TRUE)), image_mad=pad(mad))


@dataclasses.dataclass(frozen=True)
class EpisodeView:
    """Everything shown for one selected episode."""

    dataset_index: int
    episode_index: int
    title: str
    """E.g. ``"pairs/default/real #3"``."""
    task: TaskSpec | None
    main: Track
    """The track drawn solid: the episode itself, or reality in a pair."""
    ghost: Track | None = None
    """The sim track of a pair (translucent arm, left image), else None."""
    divergence: Divergence | None = None
    notes: tuple[str, ...] = ()
    """One-line remarks to show with the episode (e.g. why its pair partner is missing)."""

    @property
    def tracks(self) -> tuple[Track, ...]:
        return (self.main,) if self.ghost is None else (self.main, self.ghost)

    @property
    def num_frames(self) -> int:
        """Frames on the timeline: the longest track's."""
        return max(t.length for t in self.tracks)

    @property
    def paired(self) -> bool:
        return self.ghost is not None

    def clamp(self, t: int) -> int:
        """A timeline frame in range ``0 .. num_frames - 1``."""
        return int(min(max(int(t), 0), self.num_frames - 1))

    def camera_image(self, t: int, scale: int) -> np.ndarray:
        """The camera image of frame ``t``, upscaled ``scale``× with nearest neighbours.

        A pair shows three tiles side by side: sim, reality, and
        ``IMAGE_DIFF_GAIN`` × |sim - real| in grey.
        """
        if self.ghost is None:
            return upscale(self.main.image(t), scale)
        sim, real = self.ghost.image(t), self.main.image(t)
        tiles = [sim, real]
        if sim.shape == real.shape:
            diff = np.abs(sim.astype(np.int16) - real.astype(np.int16)).mean(axis=2) * IMAGE_DIFF_GAIN
            tiles.append(np.repeat(np.clip(diff, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
        h = max(x.shape[0] for x in tiles)
        tiles = [np.pad(x, ((0, h - x.shape[0]), (0, 0), (0, 0))) for x in tiles]
        gap = np.full((h * scale, 4, 3), 255, np.uint8)
        parts: list[np.ndarray] = []
        for i, tile in enumerate(tiles):
            if i:
                parts.append(gap)
            parts.append(upscale(tile, scale))
        return np.concatenate(parts, axis=1)


def upscale(image: np.ndarray, scale: int) -> np.ndarray:
    """Nearest-neighbour upscaling of an ``(H, W, 3)`` image by an integer factor (keeps pixels crisp)."""
    if scale < 1:
        raise ValueError(f"image scale: expected an integer >= 1, got {scale}")
    return np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)


def build_view(catalog: Catalog, dataset_index: int, episode_index: int) -> EpisodeView:
    """Load one episode (and its pair partner's episode of the same index) into an :class:`EpisodeView`.

    Raises what loading raises (:class:`~simreal.data.DatasetError` for bad files).
    """
    entry = catalog.entry(dataset_index)
    arrays = catalog.episodes.get(dataset_index, episode_index)
    title = f"{entry.name} #{episode_index}"
    notes: list[str] = []
    if entry.task_problem:
        notes.append(entry.task_problem)
    if entry.pair is not None and entry.pair.problem:
        notes.append(entry.pair.problem)
    partner = catalog.partner(entry)
    if partner is not None and episode_index >= partner.num_episodes:
        notes.append(f"{partner.path}: pair partner has {partner.num_episodes} episodes, none pairs with #{episode_index}")
        partner = None
    if partner is None:
        return EpisodeView(dataset_index, episode_index, title, entry.task, Track("episode", arrays), notes=tuple(notes))
    assert entry.pair is not None
    other = catalog.episodes.get(partner.index, episode_index)
    sim_arrays, real_arrays = (arrays, other) if entry.pair.role == "sim" else (other, arrays)
    sim, real = Track("sim", sim_arrays), Track("real", real_arrays)
    n = max(sim.length, real.length)
    return EpisodeView(
        dataset_index,
        episode_index,
        title,
        entry.task,
        main=real,
        ghost=sim,
        divergence=pair_divergence(sim, real, n),
        notes=tuple(notes),
    )
