"""Scripted experts, one per task: sanity checks and a source of offline data.

They act like an operator-calibrated robot: from the observation's
proprioception (``ee_pos``, FK on measured joints), the task's calibrated goal
(``info["goal_pos"]`` at reset), and for push the cube as seen by the camera
(its colour centroid back-projected onto the table with the nominal camera
calibration). They never read simulator ground truth.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from simreal import constants as C
from simreal import scene
from simreal.tasks import ACTION_SCALE_M_S, CTRL_DT_S, TaskSpec, cube_blob_px, get_task

_STEP_M = ACTION_SCALE_M_S * CTRL_DT_S  # EE travel of one step at full action: 5 mm


class GoToExpert:
    """Reach and position: a proportional law toward the goal, saturated at full speed."""

    def __init__(self, task: TaskSpec, gain: float = 0.6) -> None:
        self.task, self.gain = task, gain
        self.goal_m: np.ndarray | None = None

    def reset(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
        self.goal_m = np.asarray(info[C.INFO_GOAL_POS], dtype=np.float64)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        err = self.goal_m - np.asarray(obs[C.OBS_EE_POS], dtype=np.float64)
        a = np.clip(self.gain * err / _STEP_M, -1.0, 1.0)
        return a[: self.task.action_dim].astype(np.float32)


class PushExpert:
    """Push: line up behind the cube, push it along y onto the goal's line, then along x to the goal.

    The cube is located from the camera each step (``cube_centroid_px`` then
    ray-plane intersection at cube-centre height); while it is not visible the
    last estimate is kept.
    """

    def __init__(self, task: TaskSpec, camera: scene.CameraSpec | None = None,
                 standoff_m: float = 0.06, gain: float = 0.6) -> None:
        camera = task.camera if camera is None else camera
        self.task, self.camera, self.standoff_m, self.gain = task, camera, standoff_m, gain
        self.goal_xy: np.ndarray | None = None
        self.cube_xy: np.ndarray | None = None

    def reset(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
        self.goal_xy = np.asarray(info[C.INFO_GOAL_POS], dtype=np.float64)[:2]
        image = obs[C.OBS_IMAGE]
        self._cam = dataclasses.replace(self.camera, width_px=image.shape[1], height_px=image.shape[0])
        self.phase = "approach"
        self.axis = 1
        self._push_sign = 1.0
        # Calibrate the camera on two known points: the cube's start and the goal marker.
        # The offsets between where they are seen and where the nominal camera model
        # projects them absorb camera-pose errors; between the two points they are
        # interpolated along the start-goal line.
        start = np.asarray(info[C.INFO_CUBE_START_POS], dtype=np.float64)
        self.cube_xy = start[:2].copy()
        self._start_xy = start[:2].copy()
        uv, self._full_px = cube_blob_px(image)
        self._bias_start_px = np.zeros(2) if uv is None else uv - self._project(start[:2], CENTROID_HEIGHT_M)
        goal_uv = _green_centroid_px(image)
        self._bias_goal_px = (
            self._bias_start_px if goal_uv is None else goal_uv - self._project(self.goal_xy, scene.GOAL_MARKER_HEIGHT_M)
        )

    def _project(self, xy: np.ndarray, z_m: float) -> np.ndarray:
        return self._cam.project(np.array([xy[0], xy[1], scene.TABLE_TOP_Z_M + z_m]))

    def _unproject(self, uv: np.ndarray) -> np.ndarray:
        plane_z = scene.TABLE_TOP_Z_M + CENTROID_HEIGHT_M
        xy = self._cam.unproject_to_plane(uv - self._bias_start_px, plane_z)[:2]
        line = self.goal_xy - self._start_xy
        t = float(np.clip((xy - self._start_xy) @ line / max(line @ line, 1e-9), 0.0, 1.0))
        bias = (1.0 - t) * self._bias_start_px + t * self._bias_goal_px
        return self._cam.unproject_to_plane(uv - bias, plane_z)[:2]

    def _update_cube(self, obs: dict[str, np.ndarray]) -> None:
        """Locate the cube from the camera; while the hand hides part of it, dead-reckon instead.

        A partly hidden cube has a shifted centroid. When fewer than 80% of the pixels
        seen at reset match, a cube in contact with the pushing EE is placed just ahead of
        it along the push direction; otherwise the last estimate is kept.
        """
        uv, n = cube_blob_px(obs[C.OBS_IMAGE])
        if uv is not None and n >= OCCLUSION_FRACTION * self._full_px:
            self.cube_xy = self._unproject(uv)
        elif self.phase == "push":
            ee = np.asarray(obs[C.OBS_EE_POS], dtype=np.float64)[:2]
            d = np.zeros(2)
            d[self.axis] = self._push_sign
            gap_m = float((self.cube_xy - ee) @ d)
            if gap_m < CONTACT_M + 0.005:  # in contact by the last estimate: the cube moves with the EE
                self.cube_xy = np.where(d != 0, ee + d * CONTACT_M, self.cube_xy)

    def _push_direction(self) -> tuple[np.ndarray, float]:
        """Axis-aligned push direction and remaining distance: first align y, then push along x.

        A flat fingertip pushing a cube's flat face moves it along the face normal, so the
        expert pushes along the axes (the cube barely turns) instead of along the diagonal.
        """
        err = self.goal_xy - self.cube_xy
        if self.axis == 1 and abs(err[1]) < 0.006:
            self.axis = 0
        elif self.axis == 0 and abs(err[1]) > 0.02:
            self.axis = 1
        d = np.zeros(2)
        if self.phase != "push":
            self._push_sign = float(np.sign(err[self.axis]) or 1.0)
        d[self.axis] = self._push_sign
        return d, abs(float(err[self.axis]))

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self._update_cube(obs)
        ee = np.asarray(obs[C.OBS_EE_POS], dtype=np.float64)[:2]
        err = self.goal_xy - self.cube_xy
        if np.linalg.norm(err) < DONE_RADIUS_M or (self.axis == 0 and err[0] < 0.5 * DONE_RADIUS_M):
            return np.zeros(2, np.float32)  # close enough, or pushed past in x: never walk around to pull back
        prev_axis = self.axis
        d, dist = self._push_direction()
        if self.axis != prev_axis:
            self.phase = "approach"
        rel = ee - self.cube_xy
        along = float(rel @ d)  # < 0 when the EE is behind the cube (on the far side from the goal)
        lateral = rel - along * d
        lat = float(np.linalg.norm(lateral))
        # Phases with hysteresis: "approach" lines the EE up behind the cube, "push" drives it
        # along d and falls back to "approach" when contact is lost.
        if self.phase == "push" and (lat > 0.02 or along > -0.02 or along < -self.standoff_m - 0.03):
            self.phase = "approach"
        if self.phase != "push" and lat < 0.004 and abs(along + self.standoff_m) < 0.006:
            self.phase = "push"
        if self.phase == "push":
            v = d * min(dist, _STEP_M) - 1.0 * lateral
        elif along > -0.6 * self.standoff_m:
            # Beside or in front of the cube: step back along -d and out sideways, away from it.
            side = lateral / lat if lat > 1e-6 else np.array([-d[1], d[0]])
            v = -d * _STEP_M + side * max(CUBE_CLEAR_M - lat, 0.0)
        else:
            v = (self.cube_xy - d * self.standoff_m) - ee  # line up behind the cube
        a = np.clip(self.gain * v / _STEP_M, -1.0, 1.0)
        return a.astype(np.float32)


DONE_RADIUS_M = 0.006
CONTACT_M = scene.CUBE_HALF_SIZE_M + 0.011
"""EE-to-cube-centre distance while pushing: half the cube plus half the closed fingers."""
OCCLUSION_FRACTION = 0.8
"""The push expert stops once its cube estimate is this close to the goal (success radius: 2.5 cm)."""
CUBE_CLEAR_M = scene.CUBE_HALF_SIZE_M + 0.035
CENTROID_HEIGHT_M = 1.6 * scene.CUBE_HALF_SIZE_M
"""Height above the table at which the cube's colour centroid is back-projected."""
"""Lateral clearance the push expert keeps from the cube while it walks around it."""


def _green_centroid_px(image: np.ndarray) -> np.ndarray | None:
    """Centroid (u, v) of the green goal marker, segmented in HSV; None when not visible."""
    import cv2

    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    m = cv2.moments(cv2.inRange(hsv, (40, 120, 50), (85, 255, 255)), binaryImage=True)
    if m["m00"] < 3:
        return None
    return np.array([m["m10"] / m["m00"] + 0.5, m["m01"] / m["m00"] + 0.5])


def make_expert(task: str | TaskSpec, camera: scene.CameraSpec | None = None):
    """The scripted expert of ``task``: call ``reset(obs, info)`` each episode, then ``expert(obs) -> action``."""
    spec = get_task(task) if isinstance(task, str) else task
    if spec.name == "push":
        return PushExpert(spec, camera)
    return GoToExpert(spec)
