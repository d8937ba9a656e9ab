"""``MujocoBridge``: reality for the platform, a MuJoCo Panda behind the ``RobotBridge`` interface.

Reality is one fixed world: at construction the bridge draws one ``GapSample``
from its ``GapSpec`` with ``gap_seed`` and compiles the model with it
(``simreal.real_bridge._mjcf_build``). Per episode only the noise streams are
reseeded (``set_noise_seed``), so the same seed gives the same episode.

One control step (``send_action``, 0.1 s):

1. action noise (gap) is added to the commanded EE velocity;
2. the shared casadi QP turns it into joint targets (``ControlledPandaBridge``);
3. control latency (gap) delays the joint-target increments by ``latency_steps`` control steps;
4. MuJoCo tracks the target, linearly interpolated from the measured ``q`` across
   ``substeps`` physics steps of ``timestep_s`` (see ``_mjcf_build``).

Rendering uses MuJoCo's own OpenGL renderer through EGL (Mesa llvmpipe on a
CPU-only machine; ``_mj_render``) into a 64×64 offscreen buffer with no
multisampling, no shadows and one light, followed by the sensor gap (blur,
pixel noise, JPEG). About 0.7 ms a frame here, against ~75 ms with MuJoCo's
default render settings.

With ``real_time=True`` reality behaves like a physical arm's velocity
interface: a background thread steps the physics at wall-clock rate and keeps
executing the last joint velocity until a new command arrives or ``stop()``
zeroes it; this is what the ``SafetyLayer`` watchdog is tested against.
"""

from __future__ import annotations

import collections
import os
import threading
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first `import mujoco` anywhere in the process

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from simreal import scene  # noqa: E402
from simreal.real_bridge import _mjcf_build  # noqa: E402
from simreal.real_bridge._mj_render import OffscreenRenderer  # noqa: E402
from simreal.real_bridge.bridge import ACTION_EE_VEL, ControlledPandaBridge  # noqa: E402
from simreal.real_bridge.gap import GapSample, GapSpec, resolve_gap  # noqa: E402
from simreal.tasks import CTRL_DT_S, InitialState, TaskSpec  # noqa: E402

DEFAULT_TIMESTEP_S = 0.005
"""Physics step; 20 substeps per 0.1 s control period (stable with the implicit-fast integrator)."""
REAL_TIME_CHUNK_S = 0.01
"""In real-time mode the physics thread advances in chunks of this many seconds of simulated time."""


class MujocoBridge(ControlledPandaBridge):
    """The MuJoCo stand-in for the physical Panda, with a sim-to-real gap applied.

    Args:
        task: the task whose scene is built (reach has no cube; push draws the goal disc).
        camera: the fixed camera (image size, pose, field of view; the gap offsets the pose); None: ``task.camera``.
        gap: a preset name, a ``GapSpec``, or None for the gap-free world.
        gap_seed: seed of the one draw of this reality's ``GapSample``.
        real_time: run physics in a background thread at wall-clock rate (velocity interface).
        timestep_s: physics step; must divide ``CTRL_DT_S`` into a whole number of substeps.
    """

    def __init__(
        self,
        task: TaskSpec,
        camera: scene.CameraSpec | None = None,
        gap: str | GapSpec | None = "default",
        gap_seed: int = 0,
        real_time: bool = False,
        timestep_s: float = DEFAULT_TIMESTEP_S,
    ) -> None:
        super().__init__(task, camera, real_time=real_time)
        substeps = CTRL_DT_S / timestep_s if timestep_s > 0 else 0.5
        if abs(substeps - round(substeps)) > 1e-9:
            raise ValueError(
                f"timestep_s must be > 0 and divide the control period {CTRL_DT_S} s evenly, got {timestep_s}"
            )
        self.gap: GapSpec = resolve_gap(gap)
        self.gap_seed = int(gap_seed)
        self.gap_sample: GapSample = self.gap.sample(np.random.default_rng(self.gap_seed))
        self.timestep_s = float(timestep_s)
        self.substeps = int(round(substeps))
        self.model, self.layout = _mjcf_build.build_reality_model(task, self.camera, self.gap_sample, self.timestep_s)
        self.data = mujoco.MjData(self.model)
        self._lock = threading.RLock()
        """Guards ``self.data``: the real-time physics thread and the caller both touch it."""
        self._latency_queue: collections.deque[np.ndarray] = collections.deque()
        self._renderer: OffscreenRenderer | None = None
        self._mjv_camera = mujoco.MjvCamera()
        self._mjv_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjv_camera.fixedcamid = self.layout.camera_id
        self._gl_renderer_name = ""
        self._physics_thread: threading.Thread | None = None
        self._physics_stop = threading.Event()
        self.set_noise_seed(self.gap_seed)
        # A valid state before the first reset_scene (engine_info, ground truth): arm at home, cube and goal
        # where the task's first draw puts them.
        self._engine_reset(scene.Q_HOME.copy(), task.sample_initial_state(np.random.default_rng(0)))

    # -- seeding ---------------------------------------------------------------------

    def set_noise_seed(self, seed: int) -> None:
        """Reseed the per-frame pixel noise and per-step action noise; call before ``reset_scene``.

        The two streams are independent children of one ``SeedSequence``, so
        rendering more or fewer frames never shifts the action noise.
        """
        pixel_ss, action_ss = np.random.SeedSequence(int(seed)).spawn(2)
        self._pixel_rng = np.random.default_rng(pixel_ss)
        self._action_rng = np.random.default_rng(action_ss)

    # -- actions -----------------------------------------------------------------------

    def send_action(self, action: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Apply one control period; the returned ``ee_vel_m_s`` is the command as sent.

        The action noise of the gap belongs to the world, not to the command:
        the velocity the arm actually executed is returned as ``ee_vel_executed_m_s``.
        """
        v = np.asarray(action[ACTION_EE_VEL], dtype=np.float64)
        std = self.gap_sample.action_noise_std_m_s
        v_exec = v + std * self._action_rng.standard_normal(3) if std > 0 else v
        applied = super().send_action({ACTION_EE_VEL: v_exec})
        applied["ee_vel_executed_m_s"] = applied[ACTION_EE_VEL]
        applied[ACTION_EE_VEL] = v.copy()
        return applied

    # -- engine hooks ---------------------------------------------------------------------

    def _engine_connect(self) -> None:
        self._renderer = OffscreenRenderer(self.model, self.camera.width_px, self.camera.height_px)
        self._gl_renderer_name = self._renderer.gl_renderer
        if self.real_time:
            self._physics_stop.clear()
            self._physics_thread = threading.Thread(
                target=self._run_physics, name="simreal-mujoco-physics", daemon=True
            )
            self._physics_thread.start()

    def _engine_disconnect(self) -> None:
        if self._physics_thread is not None:
            self._physics_stop.set()
            self._physics_thread.join(timeout=2.0)
            self._physics_thread = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _engine_reset(self, q: np.ndarray, state: InitialState) -> None:
        m, d, lay = self.model, self.data, self.layout
        with self._lock:
            mujoco.mj_resetData(m, d)
            d.qpos[lay.arm_qpos_adr] = q
            d.qpos[lay.finger_qpos_adr] = scene.FINGER_POS_M
            d.act[lay.arm_ref_act_adr] = q
            d.ctrl[lay.finger_act] = scene.FINGER_POS_M
            if lay.cube_qpos_adr is not None:
                cube = state.cube_pos_m
                if cube is None:  # reach: the cube rests off to the side, out of view
                    cube = np.asarray(scene.CUBE_PARKED_POS_M, dtype=np.float64)
                half_yaw = 0.5 * float(state.cube_yaw_rad)
                a = lay.cube_qpos_adr
                d.qpos[a : a + 3] = cube
                d.qpos[a + 3 : a + 7] = [np.cos(half_yaw), 0.0, 0.0, np.sin(half_yaw)]  # quat_wxyz about z
            if lay.goal_mocap is not None:
                d.mocap_pos[lay.goal_mocap] = [state.goal_pos_m[0], state.goal_pos_m[1], scene.TABLE_TOP_Z_M]
            self._latency_queue = collections.deque(np.zeros(7) for _ in range(self.gap_sample.latency_steps))
            mujoco.mj_forward(m, d)

    def _engine_track(self, q: np.ndarray, q_target: np.ndarray, dq: np.ndarray) -> None:
        """Track the joint target over one control period, ``latency_steps`` control steps late.

        Latency delays the *increment* ``q_target - q`` of each command (the arm
        executes the motion commanded N steps ago, starting from where it is
        now), so a latency shifts motion in time without changing its speed.
        The target ramps linearly from the measured joints: activation
        ``q_ref = q_now`` and control ``dq_ref = increment / ctrl_dt``. In
        real-time mode only the command is set; the physics thread runs it.
        """
        lay, d = self.layout, self.data
        with self._lock:
            self._latency_queue.append(np.asarray(q_target, float) - np.asarray(q, float))
            increment = self._latency_queue.popleft()
            q_now = d.qpos[lay.arm_qpos_adr].copy()
            dq_ref = increment / self.ctrl_dt_s
            d.act[lay.arm_ref_act_adr] = q_now
            d.ctrl[lay.arm_ref_act] = dq_ref
            d.ctrl[lay.arm_vel_act] = dq_ref
            if not self.real_time:
                mujoco.mj_step(self.model, d, nstep=self.substeps)
                # mj_step leaves body poses at the start of its last substep; bring them to the final
                # qpos, so that ground truth and the rendered image match the measured joints.
                mujoco.mj_kinematics(self.model, d)

    def _engine_hold(self) -> None:
        """Zero the held joint velocity and pin the target to the present joints (the arm stops)."""
        lay, d = self.layout, self.data
        with self._lock:
            d.act[lay.arm_ref_act_adr] = d.qpos[lay.arm_qpos_adr]
            d.ctrl[lay.arm_ref_act] = 0.0
            d.ctrl[lay.arm_vel_act] = 0.0
            self._latency_queue = collections.deque(np.zeros(7) for _ in range(self.gap_sample.latency_steps))

    def _engine_joint_pos(self) -> np.ndarray:
        with self._lock:
            return self.data.qpos[self.layout.arm_qpos_adr].copy()

    def _engine_render(self) -> np.ndarray:
        if self._renderer is None:
            raise RuntimeError("MujocoBridge renderer is not open: call connect() first")
        with self._lock:
            self._renderer.update_scene(self.data, self._mjv_camera)
        image = self._renderer.render()
        return self.gap_sample.apply_sensor_gap(image, self._pixel_rng)

    def _engine_ee_pos(self) -> np.ndarray:
        with self._lock:
            return self.data.xpos[self.layout.ee_body].copy()

    def _engine_cube_pos(self) -> np.ndarray | None:
        if self.layout.cube_body is None:
            return None
        with self._lock:
            return self.data.xpos[self.layout.cube_body].copy()

    # -- real time ----------------------------------------------------------------------

    def _run_physics(self) -> None:
        """Step the physics at wall-clock rate, executing the held command, until disconnect."""
        nstep = max(1, int(round(REAL_TIME_CHUNK_S / self.timestep_s)))
        chunk_s = nstep * self.timestep_s
        next_s = time.monotonic()
        while not self._physics_stop.is_set():
            with self._lock:
                mujoco.mj_step(self.model, self.data, nstep=nstep)
                mujoco.mj_kinematics(self.model, self.data)
            next_s += chunk_s
            delay = next_s - time.monotonic()
            if delay > 0:
                self._physics_stop.wait(delay)
            elif delay < -0.1:
                next_s = time.monotonic()  # fell far behind (loaded machine): do not burst to catch up

    # -- facts -----------------------------------------------------------------------------

    @property
    def sim_time_s(self) -> float:
        """Simulated seconds since the last reset."""
        with self._lock:
            return float(self.data.time)

    def engine_info(self) -> dict[str, Any]:
        return {
            "engine": type(self).__name__,
            "mujoco_version": mujoco.__version__,
            "timestep_s": self.timestep_s,
            "substeps": self.substeps,
            "integrator": "implicitfast",
            "renderer": f"MuJoCo OpenGL offscreen (mjr), MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}"
            + (f", {self._gl_renderer_name}" if self._gl_renderer_name else ""),
            "real_time": self.real_time,
            "gap": self.gap.to_dict(),
            "gap_seed": self.gap_seed,
            "gap_sample": self.gap_sample.summary(),
        }
