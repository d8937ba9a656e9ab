"""The physical scene both worlds build: robot asset, table, cube, goal marker and camera.

Everything here is engine-agnostic data. PyBullet (``simreal.sim``) and MuJoCo
(``simreal.real_bridge``) each build this scene their own way, and the
difference between the two builds *is* the engine floor of the sim-to-real gap.

Frames. The world frame ``o`` has its origin at the Panda's base (``panda_link0``),
x pointing away from the robot, z up; the table top is the plane z = 0.
All lengths are metres, angles radians, times seconds.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import numpy as np

# --- robot asset -----------------------------------------------------------------

PANDA_URDF_RELPATH = os.path.join("franka_panda", "panda.urdf")
"""The Panda URDF inside ``pybullet_data`` (ships with the pybullet wheel)."""

ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
EE_FRAME = "panda_grasptarget"
"""End-effector frame: the point between the fingertips, 0.105 m below the hand."""

FINGER_POS_M = 0.0
"""The fingers are held closed (each finger joint at 0 m opening) in every task."""

Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, math.pi / 4], dtype=np.float64)
"""A comfortable gripper-down configuration above the task areas, used as the IK seed
and as the controller's posture reference."""


@functools.lru_cache(maxsize=1)
def panda_urdf_path() -> str:
    """Absolute path of the Panda URDF shipped in ``pybullet_data``; never downloads."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), PANDA_URDF_RELPATH)
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"Panda URDF not found at {path!r}: reinstall the 'pybullet' wheel, which ships pybullet_data"
        )
    return path


def panda_package_dir() -> str:
    """Directory that the URDF's ``package://`` mesh URIs are relative to."""
    return os.path.dirname(panda_urdf_path())


# --- table, cube, goal marker ------------------------------------------------------

TABLE_TOP_Z_M = 0.0
TABLE_CENTER_XY_M = (0.45, 0.0)
TABLE_HALF_EXTENTS_M = (0.6, 0.6, 0.02)
"""Table box half extents (x, y, z); its top face is at z = TABLE_TOP_Z_M."""

CUBE_HALF_SIZE_M = 0.02
CUBE_MASS_KG = 0.1
CUBE_FRICTION = 0.5

CUBE_PARKED_POS_M = (0.30, 0.45, TABLE_TOP_Z_M + CUBE_HALF_SIZE_M)
"""Where the cube rests in tasks that do not use it (reach): on the table, off to the side,
outside the camera's view and the arm's motion, so ``cube_pos_true`` is always a real position."""

GOAL_MARKER_RADIUS_M = 0.03
GOAL_MARKER_HEIGHT_M = 0.001
"""The push goal is drawn on the table as a thin disc (visual only, no collision)."""

# Nominal RGB colours in [0, 1]. The gap's visual knobs perturb these in reality.
COLOR_TABLE = (0.55, 0.50, 0.45)
COLOR_CUBE = (0.85, 0.10, 0.10)
COLOR_GOAL = (0.10, 0.70, 0.20)
COLOR_ROBOT = (0.92, 0.92, 0.92)
COLOR_BACKGROUND = (0.30, 0.32, 0.36)


# --- camera -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """A fixed pinhole camera, looking from ``eye_pos_m`` at ``target_pos_m``.

    ``fovy_deg`` is the vertical field of view; images are square, so it is also
    the horizontal one. Pixel coordinates are ``(u, v)`` = (column, row) with the
    origin at the top-left pixel's corner.
    """

    eye_pos_m: tuple[float, float, float] = (1.05, 0.0, 0.62)
    target_pos_m: tuple[float, float, float] = (0.50, 0.0, 0.08)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fovy_deg: float = 40.0
    width_px: int = 64
    height_px: int = 64
    near_m: float = 0.05
    far_m: float = 3.0

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(
                f"camera image size must be positive, got width_px={self.width_px}, height_px={self.height_px}"
            )
        if not 1.0 <= self.fovy_deg <= 170.0:
            raise ValueError(f"camera fovy_deg must be in [1, 170], got {self.fovy_deg}")

    def oRcam(self) -> np.ndarray:
        """Rotation of the camera frame in the world, OpenCV convention: x right, y down, z forward."""
        eye = np.asarray(self.eye_pos_m, float)
        fwd = np.asarray(self.target_pos_m, float) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(self.up, float))
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        return np.stack([right, down, fwd], axis=1)

    def intrinsics(self) -> np.ndarray:
        """3x3 pinhole matrix K in pixels."""
        f_px = 0.5 * self.height_px / math.tan(math.radians(self.fovy_deg) / 2.0)
        return np.array([[f_px, 0.0, self.width_px / 2.0], [0.0, f_px, self.height_px / 2.0], [0.0, 0.0, 1.0]])

    def project(self, opoints_m: np.ndarray) -> np.ndarray:
        """Project world points ``(..., 3)`` to pixel coordinates ``(..., 2)`` as (u, v)."""
        pts = np.asarray(opoints_m, float)
        cam = (pts - np.asarray(self.eye_pos_m)) @ self.oRcam()  # (..., 3) in camera frame
        uvw = cam @ self.intrinsics().T
        return uvw[..., :2] / uvw[..., 2:3]

    def unproject_to_plane(self, uv_px: np.ndarray, plane_z_m: float) -> np.ndarray:
        """World point (3,) where the ray through pixel ``uv_px`` (u, v) meets the plane z = ``plane_z_m``."""
        uv1 = np.array([uv_px[0], uv_px[1], 1.0])
        ray = self.oRcam() @ (np.linalg.inv(self.intrinsics()) @ uv1)  # world-frame direction
        eye = np.asarray(self.eye_pos_m, float)
        t = (plane_z_m - eye[2]) / ray[2]
        return eye + t * ray


DEFAULT_CAMERA = CameraSpec()
"""The camera of the planar tasks (position, push): in front of the robot, looking down at the table.
The 0.26 x 0.26 m area spans about 34 x 27 px of the 64 x 64 image."""

REACH_CAMERA = CameraSpec(eye_pos_m=(1.10, 0.50, 0.50), target_pos_m=(0.48, 0.0, 0.22), fovy_deg=42.0)
"""The reach camera: in front of the robot and to its +y side, at about the height of the 3-D motion area.

Reach has no visual goal, so the agent reads the end effector's absolute position from the image. Seen
from the front (``DEFAULT_CAMERA``), a hand at the reach height sits at the image's top edge on a uniform
table and ±y is a near mirror image; from this oblique view the whole area, hand included, lies within
u 10-50, v 13-50 px, the robot's base column stays in view as a landmark, and +y (toward the camera) is
not a mirror of -y. The paper only asks for "a fixed RGB camera whose view can cover the motion area"
(Fig. 2), and its three scenes are framed separately.
"""
