"""Task definitions of the DayDreaming paper (section III): reach, position, push.

One engine-agnostic ``TaskSpec`` per task says where the end effector (EE) may
move, how episodes start, how reward is computed (eq. (11)), and when an
episode terminates or is truncated. Both worlds use the same spec, so that
``reset(seed=s)`` draws the same initial state in sim and in reality.

Frames and units follow ``simreal.scene``: world frame at the robot base, metres,
seconds. The control period is ``CTRL_DT_S`` (10 Hz) and a normalised action
component of 1 commands ``ACTION_SCALE_M_S`` (0.05 m/s) along that axis.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from simreal import scene

CTRL_DT_S = 0.1
"""Control period: 10 Hz, as in the paper."""
ACTION_SCALE_M_S = 0.05
"""EE speed per axis for a normalised action of 1 (paper: velocities in [-0.05, 0.05] m/s)."""
MAX_EPISODE_STEPS = 200
"""Episodes are truncated after this many control steps (paper section III)."""
REWARD_THRESHOLD_M = 0.007
"""Eq. (11): within 7 mm of the goal the reward is 1."""
OUT_OF_AREA_REWARD = -0.1
"""Reward of the step that leaves the motion area; the episode then terminates."""
SAFETY_MARGIN_M = 0.03
"""The safety box is the motion area grown by this margin on every side."""

TASK_NAMES = ("reach", "position", "push")
TaskName = Literal["reach", "position", "push"]


def eq11_reward(distance: float | np.ndarray, diagonal: float, threshold: float) -> float | np.ndarray:
    """Eq. (11) of the DayDreaming paper: r = (1 - d_g / d_m) / 1.25 if d_g > threshold else 1.

    ``distance`` is d_g (EE-goal distance for reach/position, cube-goal distance
    in pixels for push), ``diagonal`` is d_m, the diagonal of the motion area in
    the same units, and ``threshold`` is 7 mm in those units.
    """
    d = np.asarray(distance, dtype=np.float64)
    r = np.where(d > threshold, (1.0 - d / diagonal) / 1.25, 1.0)
    return float(r) if r.ndim == 0 else r


@dataclasses.dataclass(frozen=True)
class InitialState:
    """Everything ``reset`` draws: identical in both worlds for the same seed."""

    ee_pos_m: np.ndarray  # (3,) world frame
    goal_pos_m: np.ndarray  # (3,) world frame
    cube_pos_m: np.ndarray | None  # (3,) world frame cube centre, None where the task has no cube
    cube_yaw_rad: float = 0.0


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task: motion area, start distribution, goal, reward and termination.

    The motion area is the axis-aligned box ``[area_lo_m, area_hi_m]``. Planar
    tasks move at the fixed height ``plane_z_m`` and check only x/y against the
    area; their area's z-extent is a thin slab around the plane.
    """

    name: TaskName
    area_lo_m: tuple[float, float, float]
    area_hi_m: tuple[float, float, float]
    planar: bool
    plane_z_m: float | None = None
    goal_pos_m: tuple[float, float, float] | None = None
    """Fixed goal (reach: EE goal; push: centre of the goal area on the table). None for position."""
    has_cube: bool = False
    cube_area_lo_m: tuple[float, float] | None = None
    cube_area_hi_m: tuple[float, float] | None = None
    ee_start_lo_m: tuple[float, float, float] | None = None
    """Sub-box of the area the EE starts in (push: the back third); None means the whole area."""
    ee_start_hi_m: tuple[float, float, float] | None = None
    goal_radius_m: float = REWARD_THRESHOLD_M
    """Success radius: EE-goal distance (reach, position) or cube-goal distance (push)."""
    max_episode_steps: int = MAX_EPISODE_STEPS
    camera: scene.CameraSpec = scene.DEFAULT_CAMERA
    """The task's fixed camera (both worlds render it; reality adds the gap's pose offset)."""

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.area_lo_m), np.asarray(self.area_hi_m)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise ValueError(f"task {self.name}: area_lo_m must be < area_hi_m per axis, got {lo} and {hi}")
        if self.planar and self.plane_z_m is None:
            raise ValueError(f"task {self.name}: a planar task needs plane_z_m")
        if self.max_episode_steps <= 0:
            raise ValueError(f"task {self.name}: max_episode_steps must be positive, got {self.max_episode_steps}")

    # -- geometry ------------------------------------------------------------------

    @property
    def action_dim(self) -> int:
        """3 (x, y, z velocity) for reach, 2 (x, y) for the planar tasks."""
        return 2 if self.planar else 3

    @property
    def area_diagonal_m(self) -> float:
        """d_m of eq. (11): the diagonal of the motion area (2-D for planar tasks)."""
        ext = np.asarray(self.area_hi_m) - np.asarray(self.area_lo_m)
        return float(np.linalg.norm(ext[:2] if self.planar else ext))

    def safety_box_m(self, margin_m: float = SAFETY_MARGIN_M) -> tuple[np.ndarray, np.ndarray]:
        """The box the SafetyLayer and the controller keep the EE inside: the area grown by ``margin_m``."""
        return np.asarray(self.area_lo_m) - margin_m, np.asarray(self.area_hi_m) + margin_m

    def out_of_area(self, ee_pos_m: np.ndarray) -> bool:
        """True when the EE has left the motion area (x/y only for planar tasks)."""
        p = np.asarray(ee_pos_m)
        axes = slice(0, 2) if self.planar else slice(0, 3)
        lo, hi = np.asarray(self.area_lo_m)[axes], np.asarray(self.area_hi_m)[axes]
        return bool(np.any(p[axes] < lo) or np.any(p[axes] > hi))

    def action_to_ee_vel(self, action: np.ndarray, ee_pos_m: np.ndarray | None = None) -> np.ndarray:
        """Map a normalised action in [-1, 1]^action_dim to a world-frame EE velocity (3,) in m/s.

        Planar tasks get a z velocity that holds the EE on ``plane_z_m`` (a P-law
        on the measured height, reaching the plane within about one control step).
        """
        a = np.asarray(action, dtype=np.float64)
        v = np.zeros(3)
        v[: self.action_dim] = np.clip(a, -1.0, 1.0) * ACTION_SCALE_M_S
        if self.planar and ee_pos_m is not None:
            v[2] = np.clip((self.plane_z_m - ee_pos_m[2]) / CTRL_DT_S, -ACTION_SCALE_M_S, ACTION_SCALE_M_S)
        return v

    # -- episodes ------------------------------------------------------------------

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        """Draw the EE start, cube pose and goal from this task's distributions."""
        lo = np.asarray(self.ee_start_lo_m if self.ee_start_lo_m is not None else self.area_lo_m)
        hi = np.asarray(self.ee_start_hi_m if self.ee_start_hi_m is not None else self.area_hi_m)
        ee = rng.uniform(lo, hi)
        if self.planar:
            ee[2] = self.plane_z_m
        cube = None
        yaw = 0.0
        if self.has_cube:
            cxy = rng.uniform(self.cube_area_lo_m, self.cube_area_hi_m)
            cube = np.array([cxy[0], cxy[1], scene.TABLE_TOP_Z_M + scene.CUBE_HALF_SIZE_M])
        if self.name == "position":
            assert cube is not None
            goal = np.array([cube[0], cube[1], self.plane_z_m])  # directly above the (calibrated) cube
        else:
            goal = np.asarray(self.goal_pos_m, dtype=np.float64)
        return InitialState(ee_pos_m=ee, goal_pos_m=goal, cube_pos_m=cube, cube_yaw_rad=yaw)

    def reward(
        self,
        ee_pos_m: np.ndarray,
        goal_pos_m: np.ndarray,
        image: np.ndarray | None = None,
        camera: scene.CameraSpec | None = None,
    ) -> float:
        """Reward of a step inside the area (eq. (11)).

        Reach and position use the measured EE position. Push measures the cube
        from the camera image (``cube_centroid_px``) and compares it with the goal
        in pixel coordinates; while the cube is not visible the reward is 0.
        """
        if self.name != "push":
            d_g = float(np.linalg.norm(np.asarray(ee_pos_m) - np.asarray(goal_pos_m)))
            return float(eq11_reward(d_g, self.area_diagonal_m, REWARD_THRESHOLD_M))
        if image is None:
            raise ValueError("task push: reward needs the camera image (the cube is measured from pixels)")
        centroid = cube_centroid_px(image)
        if centroid is None:
            return 0.0
        camera = self.camera if camera is None else camera
        goal_px, diag_px, thr_px = self.push_pixel_geometry(goal_pos_m, camera, image.shape[1], image.shape[0])
        d_px = float(np.linalg.norm(centroid - goal_px))
        return float(eq11_reward(d_px, diag_px, thr_px))

    def push_pixel_geometry(
        self, goal_pos_m: np.ndarray, camera: scene.CameraSpec, width_px: int, height_px: int
    ) -> tuple[np.ndarray, float, float]:
        """The push reward's pixel-space constants, from the nominal (calibrated) camera.

        Returns the goal's pixel position (u, v), the motion area's diagonal in
        pixels (d_m) and the 7 mm threshold in pixels, all at cube-centre height.
        """
        cam = dataclasses.replace(camera, width_px=width_px, height_px=height_px)
        z = scene.TABLE_TOP_Z_M + scene.CUBE_HALF_SIZE_M
        g = np.array([goal_pos_m[0], goal_pos_m[1], z])
        lo = np.array([self.area_lo_m[0], self.area_lo_m[1], z])
        hi = np.array([self.area_hi_m[0], self.area_hi_m[1], z])
        pts = cam.project(np.stack([g, lo, hi, g + np.array([REWARD_THRESHOLD_M, 0.0, 0.0])]))
        return pts[0], float(np.linalg.norm(pts[2] - pts[1])), float(np.linalg.norm(pts[3] - pts[0]))

    def success(self, ee_pos_m: np.ndarray, goal_pos_m: np.ndarray, cube_pos_true_m: np.ndarray | None) -> bool:
        """Ground-truth success of a step: within ``goal_radius_m`` (push: cube to goal, in the plane)."""
        if self.name == "push":
            if cube_pos_true_m is None:
                return False
            return bool(np.linalg.norm(np.asarray(cube_pos_true_m)[:2] - np.asarray(goal_pos_m)[:2]) <= self.goal_radius_m)
        return bool(np.linalg.norm(np.asarray(ee_pos_m) - np.asarray(goal_pos_m)) <= self.goal_radius_m)


def cube_blob_px(image: np.ndarray) -> tuple[np.ndarray | None, int]:
    """Segment the red cube by colour with OpenCV: its centroid (u, v) in pixels and its pixel count.

    The image is uint8 RGB ``(H, W, 3)``. Red is found in HSV space (hue near 0,
    wrapping around 180, saturated and not dark), so that moderate changes of
    lighting and cube colour in reality still segment. The centroid is None when
    no pixel matches.
    """
    import cv2

    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 (H, W, 3), got {image.dtype} {image.shape}")
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (0, 120, 60), (12, 255, 255)) | cv2.inRange(hsv, (168, 120, 60), (180, 255, 255))
    m = cv2.moments(mask, binaryImage=True)
    n = int(m["m00"])
    if n == 0:
        return None, 0
    # cv2 moments are over pixel indices; +0.5 moves to pixel centres in corner-origin coordinates.
    return np.array([m["m10"] / m["m00"] + 0.5, m["m01"] / m["m00"] + 0.5]), n


def cube_centroid_px(image: np.ndarray, min_pixels: int = 3) -> np.ndarray | None:
    """The cube's colour centroid (u, v) in pixels (``cube_blob_px``), or None when fewer than
    ``min_pixels`` pixels match (the cube is occluded or out of view)."""
    uv, n = cube_blob_px(image)
    return uv if n >= min_pixels else None


_AREA_XY = ((0.37, -0.13), (0.63, 0.13))  # 0.26 x 0.26 m, centred at (0.50, 0.00)

REACH = TaskSpec(
    name="reach",
    area_lo_m=(0.37, -0.13, 0.13),
    area_hi_m=(0.63, 0.13, 0.27),  # 0.26 x 0.26 x 0.14 m
    planar=False,
    goal_pos_m=(0.54, 0.04, 0.18),
    camera=scene.REACH_CAMERA,
)

POSITION = TaskSpec(
    name="position",
    area_lo_m=(*_AREA_XY[0], 0.08),
    area_hi_m=(*_AREA_XY[1], 0.12),
    planar=True,
    plane_z_m=0.10,
    has_cube=True,
    cube_area_lo_m=(0.475, -0.025),
    cube_area_hi_m=(0.525, 0.025),  # 0.05 x 0.05 m square
)

PUSH = TaskSpec(
    name="push",
    area_lo_m=(*_AREA_XY[0], 0.005),
    area_hi_m=(*_AREA_XY[1], 0.045),
    planar=True,
    plane_z_m=0.025,
    goal_pos_m=(0.58, 0.0, scene.TABLE_TOP_Z_M),
    has_cube=True,
    cube_area_lo_m=(0.48, -0.04),
    cube_area_hi_m=(0.51, 0.04),
    ee_start_lo_m=(0.37, -0.05, 0.025),
    ee_start_hi_m=(0.37 + 0.26 / 3.0, 0.05, 0.025),  # back third of the area, behind the cube
    goal_radius_m=0.025,
)

TASKS: dict[str, TaskSpec] = {t.name: t for t in (REACH, POSITION, PUSH)}


def get_task(name: str) -> TaskSpec:
    """The registered task called ``name``; ValueError naming the allowed names otherwise."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}: expected one of {sorted(TASKS)}") from None


def assert_finite(name: str, x: np.ndarray) -> None:
    """Raise ValueError naming ``name`` when ``x`` holds NaN or inf."""
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite, got {x}")


