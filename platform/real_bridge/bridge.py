"""The ``RobotBridge`` interface, and the shared base of the simulated Panda bridges.

``RobotBridge`` is what a driver for a physical arm implements (compare
lerobot's ``Robot``): features readable before connecting, ``connect`` /
``disconnect`` (and use as a context manager), ``reset_scene``, ``send_action``
returning the command actually applied, ``get_observation``, and optional
real-time pacing at the control rate.

The action feature is the Cartesian EE velocity ``ee_vel_m_s`` (3,) in the world
frame. ``ControlledPandaBridge`` turns it into joint targets with the shared
casadi QP (``simreal.kinematics.CartesianController``) and lets each engine
track those targets with its own actuator model; PyBullet (``simreal.sim``) and
MuJoCo (``simreal.real_bridge.mujoco_backend``) subclass it. A physical arm's
bridge can reuse the same controller or forward the velocity to its own.
"""

from __future__ import annotations

import abc
import dataclasses
import time
from typing import Any

import numpy as np

from simreal import scene
from simreal.kinematics import CartesianController, PandaKinematics, panda_kinematics
from simreal.tasks import CTRL_DT_S, InitialState, TaskSpec

ACTION_EE_VEL = "ee_vel_m_s"
OBS_JOINT_POS = "joint_pos"
OBS_IMAGE = "image"


@dataclasses.dataclass(frozen=True)
class Feature:
    """Shape and dtype of one observation or action entry."""

    shape: tuple[int, ...]
    dtype: str
    description: str = ""


class RobotBridge(abc.ABC):
    """A robot the platform can drive: a simulated engine or a physical arm's driver."""

    ctrl_dt_s: float = CTRL_DT_S

    @property
    @abc.abstractmethod
    def observation_features(self) -> dict[str, Feature]:
        """Observation entries; readable before ``connect``."""

    @property
    def action_features(self) -> dict[str, Feature]:
        """Action entries; readable before ``connect``."""
        return {ACTION_EE_VEL: Feature((3,), "float64", "commanded EE velocity, world frame, m/s")}

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool:
        """True between ``connect`` and ``disconnect``."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection (start the engine, or the driver's session)."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Stop the arm and release the connection; safe to call twice."""

    @abc.abstractmethod
    def reset_scene(self, state: InitialState) -> None:
        """Move the EE to ``state.ee_pos_m`` gripper-down and place the cube (an operator does it on hardware)."""

    @abc.abstractmethod
    def send_action(self, action: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Apply one control period of ``action``; return the command actually applied."""

    @abc.abstractmethod
    def get_observation(self) -> dict[str, np.ndarray]:
        """The camera image (H, W, 3) uint8 and measured joint positions (7,)."""

    @abc.abstractmethod
    def read_joint_pos(self) -> np.ndarray:
        """Measured arm joint positions (7,), radians; cheap (no rendering)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Command zero velocity: the arm holds its current position."""

    def ground_truth(self) -> dict[str, np.ndarray]:
        """Simulator-only ground truth: ``ee_pos_true`` and ``cube_pos_true`` (NaN where unknown)."""
        nan = np.full(3, np.nan)
        return {"ee_pos_true": nan, "cube_pos_true": nan}

    def __enter__(self) -> "RobotBridge":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


class ControlledPandaBridge(RobotBridge):
    """Base of the simulated Panda bridges: QP controller, pacing and bookkeeping.

    Subclasses implement the engine hooks (``_engine_*``). ``send_action`` reads
    the measured joints, solves the QP for joint targets, and asks the engine to
    track them for one control period. With ``real_time=True`` each call is paced
    to the wall clock at ``1 / ctrl_dt_s``.
    """

    def __init__(
        self,
        task: TaskSpec,
        camera: scene.CameraSpec | None = None,
        real_time: bool = False,
        kin: PandaKinematics | None = None,
    ) -> None:
        camera = task.camera if camera is None else camera  # None: the task's own camera
        if camera.width_px <= 0 or camera.height_px <= 0:
            raise ValueError(f"image size must be positive, got {camera.width_px}x{camera.height_px}")
        self.task = task
        self.camera = camera
        self.real_time = real_time
        self.kin = kin or panda_kinematics()
        self.controller = CartesianController(self.kin, *task.safety_box_m())
        self._connected = False
        self._next_tick_s: float | None = None
        self._last_command = np.zeros(3)
        self.timings_s: dict[str, float] = {"physics": 0.0, "render": 0.0, "controller": 0.0}
        """Cumulative seconds spent per stage, for benchmarks."""

    # -- RobotBridge ---------------------------------------------------------------

    @property
    def observation_features(self) -> dict[str, Feature]:
        return {
            OBS_IMAGE: Feature((self.camera.height_px, self.camera.width_px, 3), "uint8", "fixed camera, RGB"),
            OBS_JOINT_POS: Feature((7,), "float64", "measured arm joint positions, rad"),
        }

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        if self._connected:
            return
        self._engine_connect()
        self._connected = True
        self._next_tick_s = None

    def disconnect(self) -> None:
        if not self._connected:
            return
        self._connected = False
        self._engine_disconnect()

    def _require_connected(self) -> None:
        if not self._connected:
            raise RuntimeError(f"{type(self).__name__} is not connected: call connect() or use it as a context manager")

    def reset_scene(self, state: InitialState) -> None:
        self._require_connected()
        q = self.kin.ik(state.ee_pos_m)
        self._engine_reset(q, state)
        self._last_command = np.zeros(3)
        self._next_tick_s = None

    def send_action(self, action: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self._require_connected()
        v = np.asarray(action[ACTION_EE_VEL], dtype=np.float64)
        t0 = time.perf_counter()
        q = self._engine_joint_pos()
        q_target, dq = self.controller.joint_targets(q, v)
        t1 = time.perf_counter()
        self._engine_track(q, q_target, dq)
        t2 = time.perf_counter()
        self.timings_s["controller"] += t1 - t0
        self.timings_s["physics"] += t2 - t1
        self._last_command = v
        self._pace()
        return {ACTION_EE_VEL: v.copy(), "joint_target": q_target}

    def get_observation(self) -> dict[str, np.ndarray]:
        self._require_connected()
        t0 = time.perf_counter()
        image = self._engine_render()
        self.timings_s["render"] += time.perf_counter() - t0
        return {OBS_IMAGE: image, OBS_JOINT_POS: self._engine_joint_pos()}

    def read_joint_pos(self) -> np.ndarray:
        self._require_connected()
        return self._engine_joint_pos()

    def stop(self) -> None:
        self._require_connected()
        self._last_command = np.zeros(3)
        self._engine_hold()

    def ground_truth(self) -> dict[str, np.ndarray]:
        self._require_connected()
        cube = self._engine_cube_pos()
        return {
            "ee_pos_true": self._engine_ee_pos(),
            "cube_pos_true": np.full(3, np.nan) if cube is None else cube,
        }

    def _pace(self) -> None:
        if not self.real_time:
            return
        now = time.monotonic()
        if self._next_tick_s is None:
            self._next_tick_s = now
        self._next_tick_s += self.ctrl_dt_s
        delay = self._next_tick_s - now
        if delay > 0:
            time.sleep(delay)
        else:
            self._next_tick_s = now  # fell behind: do not try to catch up with a burst

    # -- engine hooks ----------------------------------------------------------------

    @abc.abstractmethod
    def _engine_connect(self) -> None: ...

    @abc.abstractmethod
    def _engine_disconnect(self) -> None: ...

    @abc.abstractmethod
    def _engine_reset(self, q: np.ndarray, state: InitialState) -> None:
        """Teleport the arm to ``q`` (fingers closed, zero velocity), place or hide the cube, draw the goal."""

    @abc.abstractmethod
    def _engine_track(self, q: np.ndarray, q_target: np.ndarray, dq: np.ndarray) -> None:
        """Advance the engine by one control period while its actuators track ``q_target``."""

    @abc.abstractmethod
    def _engine_hold(self) -> None:
        """Make the actuators hold the current joint positions."""

    @abc.abstractmethod
    def _engine_joint_pos(self) -> np.ndarray:
        """Measured arm joints (7,)."""

    @abc.abstractmethod
    def _engine_render(self) -> np.ndarray:
        """The camera image, uint8 (H, W, 3)."""

    @abc.abstractmethod
    def _engine_ee_pos(self) -> np.ndarray:
        """The engine's own EE position (3,) (ground truth)."""

    @abc.abstractmethod
    def _engine_cube_pos(self) -> np.ndarray | None:
        """The cube centre (3,), or None when the task has no cube."""

    def engine_info(self) -> dict[str, Any]:
        """Free-form facts about the engine build (for metadata and reports)."""
        return {"engine": type(self).__name__}
