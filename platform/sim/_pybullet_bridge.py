"""``PyBulletBridge``: the imperfect simulator, a PyBullet build of ``simreal.scene``.

One private PyBullet physics client per bridge (``bullet_client.BulletClient`` in
DIRECT mode), so several bridges coexist in one process. The scene:

- the ``pybullet_data`` Panda, fixed base at the world origin, with its URDF
  inertias (``URDF_USE_INERTIA_FROM_FILE``) and drawn with its collision meshes
  (``_assets``; rendering differs between the worlds on purpose);
- the table as a static box whose top face is the plane z = 0;
- the red cube (position, push) and, for push only, a visual-only green disc at
  the goal. Tasks without a cube have no cube body at all.

Control. ``ControlledPandaBridge`` solves the QP once per 0.1 s control period
and hands ``(q, q_target, dq)`` here. The period is integrated as
``SUBSTEPS`` = N = 12 steps of ``TIMESTEP_S`` = 1/120 s; on substep k = 0..N-1 PyBullet's
joint motors (``POSITION_CONTROL``) get the reference ``q + (q_target - q) * k / N``
(the linear interpolation from q to q_target, sampled at the start of each substep),
the feed-forward velocity ``dq`` and the URDF effort limits as maximum forces.
The fingers are held closed at ``scene.FINGER_POS_M``.

PyBullet's motor is a velocity constraint solved with the contacts: per step it
asks for the joint velocity ``Kp * (q_des - q) / dt + Kd * (dq_des - dq) + dq``
(``Kp`` = ``POSITION_GAIN``, ``Kd`` = ``VELOCITY_GAIN``), capped by the force limit.

Determinism. Every reset drops all contact state (which PyBullet would
otherwise carry into the next episode as solver warm starts) and resets the
arm's joints and motors and the cube's pose and velocity, so an episode depends only
on the reset arguments and the actions, not on what the bridge simulated
before. PyBullet in DIRECT mode is deterministic, and nothing here reads the
wall clock (``real_time`` pacing never feeds the physics).
"""

from __future__ import annotations

import functools
import importlib.metadata
from typing import Any

import numpy as np

from simreal import scene
from simreal.kinematics import PandaKinematics
from simreal.real_bridge.bridge import ControlledPandaBridge
from simreal.sim import _assets, _render
from simreal.sim._render import RENDERER_NAMES, RendererName, quiet_stdout
from simreal.tasks import CTRL_DT_S, InitialState, TaskSpec

with quiet_stdout((1, 2)):  # the import prints its build time
    import pybullet
    from pybullet_utils import bullet_client

TIMESTEP_S = 1.0 / 120.0
"""Physics step. Half PyBullet's default 1/240 s, which halves the physics cost (1/240 s made
the push step miss the 5 ms budget); the arm tracks as closely, and the pushed cube stays flat
on the table (tests/test_sim_pybullet.py checks both)."""
SUBSTEPS = int(round(CTRL_DT_S / TIMESTEP_S))
"""Physics steps per control period (12)."""
SOLVER_ITERATIONS = 50
"""Constraint-solver iterations per physics step (PyBullet's default). The solver stops early
once converged, which it does without contacts at >= 40; with 20 or 30 the arm's motors do not
converge and the arm sags under gravity (up to 2.4 mm in 5 s of zero command, against <= 0.16 mm here).
In sustained finger-cube contact all 50 run: that is what makes a pushing step cost ~1 ms more."""
POSITION_GAIN = 1.0
"""``Kp`` of PyBullet's position motor: fraction of the position error asked to close per physics step.
With the "where the arm should be now" reference (``_engine_track``) 1.0 tracks without overshoot and
halves the gravity sag of 0.5 (0.13 vs 0.19 mm in 5 s of zero command); 0.05-1.0 all track within 0.3 mm."""
VELOCITY_GAIN = 1.0
"""``Kd`` of PyBullet's position motor: weight of the feed-forward velocity error."""
FINGER_FORCE_N = 20.0
"""Finger motor force limit (the URDF effort limit of the finger joints)."""
GRAVITY_M_S2 = (0.0, 0.0, -9.81)
_PARK_Z_M = 100.0
"""Height at which bodies are parked, far from everything, while contacts are dropped at reset."""


class PyBulletBridge(ControlledPandaBridge):
    """The PyBullet sim of one task, driven through the shared Cartesian QP controller.

    Args:
        task: The task whose scene is built (cube for position/push, goal disc for push).
        camera: The fixed camera the observations are rendered from; None: ``task.camera``.
        real_time: Pace ``send_action`` to the wall clock at 10 Hz.
        renderer: ``"tiny"`` (TinyRenderer, CPU), ``"egl"`` (the EGL plugin on the
            machine's OpenGL driver) or ``"auto"`` (the fastest that works here: tiny,
            see ``simreal.sim._render``).
        kin: Kinematics shared with the controller (default: the process-wide model).
    """

    def __init__(
        self,
        task: TaskSpec,
        camera: scene.CameraSpec | None = None,
        real_time: bool = False,
        renderer: RendererName = "auto",
        kin: PandaKinematics | None = None,
    ) -> None:
        if renderer not in RENDERER_NAMES:
            raise ValueError(f"renderer must be one of {RENDERER_NAMES}, got {renderer!r}")
        super().__init__(task, camera=camera, real_time=real_time, kin=kin)
        self.renderer_requested: RendererName = renderer
        self.renderer_used: str | None = None
        self._pb: Any = None  # bullet_client.BulletClient while connected
        self._renderer: _render.Renderer | None = None
        self._egl_plugin_id = -1

    # -- connection and scene ------------------------------------------------------------

    def _engine_connect(self) -> None:
        # PyBullet prints "argv[0]=" on connect and the EGL plugin its device banner while the
        # scene is built; none of it is an error (errors raise), so the whole build is quiet.
        with quiet_stdout():
            self._pb = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
            try:
                kind = self._choose_renderer()
                self._renderer = _render.Renderer(self._pb, self.camera, kind)  # type: ignore[arg-type]
                self.renderer_used = kind
                self._build_scene()
            except BaseException:
                self._engine_disconnect()
                raise

    def _choose_renderer(self) -> str:
        """Pick and initialise the renderer (EGL must be loaded before any body exists)."""
        pb = self._pb
        order = {"auto": ("tiny", "egl"), "tiny": ("tiny",), "egl": ("egl",)}[self.renderer_requested]
        reasons = []
        for kind in order:
            if kind == "egl":
                self._egl_plugin_id = _render.load_egl_plugin(pb)
                if self._egl_plugin_id < 0:
                    reasons.append("egl: the eglRenderer plugin did not load (no usable EGL/OpenGL driver)")
                    continue
            reason = _render.probe(pb, kind)  # type: ignore[arg-type]
            if reason is None:
                return kind
            reasons.append(f"{kind}: {reason}")
            if kind == "egl":
                self._unload_egl()
        raise RuntimeError(
            f"PyBulletBridge: no renderer works for renderer={self.renderer_requested!r} ({'; '.join(reasons)}); {_render.INSTALL_HINT}"
        )

    def _build_scene(self) -> None:
        pb = self._pb
        assert self._renderer is not None
        pb.setGravity(*GRAVITY_M_S2)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=TIMESTEP_S,
            numSubSteps=0,
            numSolverIterations=SOLVER_ITERATIONS,
            enableConeFriction=0,  # Bullet's classic pyramid friction: ~15 % cheaper in contact than cones
            deterministicOverlappingPairs=1,
        )

        # Table: a static box whose top face is z = TABLE_TOP_Z_M. It is made first, alone, so that
        # TinyRenderer can capture it as the static backdrop and then skip it (see _render.Renderer).
        half = list(scene.TABLE_HALF_EXTENTS_M)
        self._table = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=pb.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half),
            baseVisualShapeIndex=pb.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[*scene.COLOR_TABLE, 1.0]),
            basePosition=[*scene.TABLE_CENTER_XY_M, scene.TABLE_TOP_Z_M - half[2]],
        )
        if self._renderer.kind == "tiny":
            self._renderer.capture_backdrop()
            pb.changeVisualShape(self._table, -1, rgbaColor=[*scene.COLOR_TABLE, 0.0])  # alpha 0: not drawn

        # Robot: fixed base at the origin, URDF inertias, light render meshes.
        self._robot = pb.loadURDF(
            _assets.light_panda_urdf_path(),
            basePosition=[0.0, 0.0, 0.0],
            useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        )
        joint_index: dict[str, int] = {}
        link_index: dict[str, int] = {pb.getBodyInfo(self._robot)[0].decode(): -1}
        max_force_n: dict[int, float] = {}
        for j in range(pb.getNumJoints(self._robot)):
            info = pb.getJointInfo(self._robot, j)  # [1] joint name, [10] effort limit, [12] child link name
            joint_index[info[1].decode()] = j
            link_index[info[12].decode()] = j
            max_force_n[j] = float(info[10])
        self._link_index = link_index
        # PyBullet places a base by its centre of mass (panda_link0's inertial origin, 5 cm up),
        # not by its URDF frame: keep that pose to put the base back after parking it.
        self._base_com_pose = pb.getBasePositionAndOrientation(self._robot)
        self._base_inertial_pos_m, self._base_inertial_quat_xyzw = pb.getDynamicsInfo(self._robot, -1)[3:5]
        self._arm_joints = [joint_index[n] for n in scene.ARM_JOINT_NAMES]
        self._finger_joints = [joint_index[n] for n in scene.FINGER_JOINT_NAMES]
        self._ee_link = link_index[scene.EE_FRAME]
        self._arm_forces_n = [max_force_n[j] for j in self._arm_joints]
        self._bind_hot_path()
        robot_rgba = [*scene.COLOR_ROBOT, 1.0]
        for link in [-1, *range(pb.getNumJoints(self._robot))]:
            pb.changeVisualShape(self._robot, link, rgbaColor=robot_rgba)

        # Cube: used by position and push; reach parks it out of view (scene.CUBE_PARKED_POS_M).
        h = [scene.CUBE_HALF_SIZE_M] * 3
        self._cube = pb.createMultiBody(
            baseMass=scene.CUBE_MASS_KG,
            baseCollisionShapeIndex=pb.createCollisionShape(pybullet.GEOM_BOX, halfExtents=h),
            baseVisualShapeIndex=pb.createVisualShape(pybullet.GEOM_BOX, halfExtents=h, rgbaColor=[*scene.COLOR_CUBE, 1.0]),
            basePosition=[0.5, 0.0, scene.TABLE_TOP_Z_M + scene.CUBE_HALF_SIZE_M],
        )
        pb.changeDynamics(self._cube, -1, lateralFriction=scene.CUBE_FRICTION)

        # Goal marker (push only): a thin visual-only disc lying on the table.
        self._goal_marker: int | None = None
        if self.task.name == "push":
            self._goal_marker = pb.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=-1,
                baseVisualShapeIndex=pb.createVisualShape(
                    pybullet.GEOM_CYLINDER,
                    radius=scene.GOAL_MARKER_RADIUS_M,
                    length=scene.GOAL_MARKER_HEIGHT_M,
                    rgbaColor=[*scene.COLOR_GOAL, 1.0],
                ),
                basePosition=self._goal_marker_pos(np.asarray(self.task.goal_pos_m, float)),
            )

        q_home = np.asarray(scene.Q_HOME, float)
        self._set_joints(q_home)
        self._hold_at(q_home)

    def _drop_contacts(self) -> None:
        """Forget every contact, so that the next episode starts from a clean solver state.

        PyBullet keeps contact manifolds between steps and warm-starts the solver
        from them; teleporting bodies does not clear them, so an episode's contacts
        would depend on the previous episode (measured: cube positions differing by
        ~1e-10 m). The broadphase drops a pair, and its manifold, once the two AABBs
        stop overlapping, so the robot and the cube are parked far apart for one
        collision pass; the caller then puts them where the episode starts.
        """
        pb = self._pb
        pb.resetBasePositionAndOrientation(self._robot, [0.0, 0.0, _PARK_Z_M], [0.0, 0.0, 0.0, 1.0])
        if self._cube is not None:
            pb.resetBasePositionAndOrientation(self._cube, [0.0, 0.0, -_PARK_Z_M], [0.0, 0.0, 0.0, 1.0])
        pb.performCollisionDetection()
        pb.resetBasePositionAndOrientation(self._robot, *self._base_com_pose)

    @staticmethod
    def _goal_marker_pos(goal_pos_m: np.ndarray) -> list[float]:
        """Disc centre: on the goal's x/y, its bottom face on the table top."""
        return [float(goal_pos_m[0]), float(goal_pos_m[1]), scene.TABLE_TOP_Z_M + 0.5 * scene.GOAL_MARKER_HEIGHT_M]

    def _unload_egl(self) -> None:
        if self._egl_plugin_id >= 0 and self._pb is not None:
            with quiet_stdout():
                self._pb.unloadPlugin(self._egl_plugin_id)
        self._egl_plugin_id = -1

    def _engine_disconnect(self) -> None:
        if self._pb is None:
            return
        self._unload_egl()
        with quiet_stdout():
            self._pb.disconnect()
        self._pb = None
        self._renderer = None

    # -- joints ------------------------------------------------------------------------

    def _set_joints(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (7,) and the fingers to closed, all at zero velocity."""
        pb = self._pb
        for j, qj in zip(self._arm_joints, q):
            pb.resetJointState(self._robot, j, float(qj), targetVelocity=0.0)
        for j in self._finger_joints:
            pb.resetJointState(self._robot, j, scene.FINGER_POS_M, targetVelocity=0.0)

    def _hold_at(self, q: np.ndarray) -> None:
        """Motor targets: arm at ``q`` (7,) with zero velocity, fingers closed."""
        self._motor_targets(q, np.zeros(len(self._arm_joints)))
        self._pb.setJointMotorControlArray(
            self._robot,
            self._finger_joints,
            pybullet.POSITION_CONTROL,
            targetPositions=[scene.FINGER_POS_M] * len(self._finger_joints),
            forces=[FINGER_FORCE_N] * len(self._finger_joints),
        )

    def _bind_hot_path(self) -> None:
        """Bind the per-substep PyBullet calls to this client once.

        ``BulletClient`` builds a new ``functools.partial`` on every attribute access;
        the control step makes ~26 such calls, so binding them once saves ~0.1 ms a step.
        """
        client_id = self._pb._client  # BulletClient's physics client id (no public accessor)
        n = len(self._arm_joints)
        self._step_simulation = functools.partial(pybullet.stepSimulation, physicsClientId=client_id)
        self._get_arm_states = functools.partial(pybullet.getJointStates, self._robot, self._arm_joints, physicsClientId=client_id)
        self._set_arm_motors = functools.partial(
            pybullet.setJointMotorControlArray,
            self._robot,
            self._arm_joints,
            pybullet.POSITION_CONTROL,
            forces=self._arm_forces_n,
            positionGains=[POSITION_GAIN] * n,
            velocityGains=[VELOCITY_GAIN] * n,
            physicsClientId=client_id,
        )

    def _motor_targets(self, q_des: np.ndarray, dq_des: np.ndarray) -> None:
        """Arm motor references: position ``q_des`` (7,) rad and feed-forward velocity ``dq_des`` (7,) rad/s."""
        self._set_arm_motors(targetPositions=q_des.tolist(), targetVelocities=dq_des.tolist())

    # -- engine hooks --------------------------------------------------------------------

    def _engine_reset(self, q: np.ndarray, state: InitialState) -> None:
        pb = self._pb
        if self.task.has_cube and state.cube_pos_m is None:
            raise ValueError(f"task {self.task.name}: reset_scene needs state.cube_pos_m, got None")
        self._drop_contacts()
        q = np.asarray(q, dtype=np.float64)
        self._set_joints(q)
        self._hold_at(q)
        if self._cube is not None:
            cube_pos_m = [float(x) for x in (scene.CUBE_PARKED_POS_M if state.cube_pos_m is None else state.cube_pos_m)]
            cube_quat_xyzw = pb.getQuaternionFromEuler([0.0, 0.0, float(state.cube_yaw_rad)])
            pb.resetBasePositionAndOrientation(self._cube, cube_pos_m, cube_quat_xyzw)
            pb.resetBaseVelocity(self._cube, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        if self._goal_marker is not None:
            pb.resetBasePositionAndOrientation(
                self._goal_marker, self._goal_marker_pos(np.asarray(state.goal_pos_m, float)), [0.0, 0.0, 0.0, 1.0]
            )

    def _engine_track(self, q: np.ndarray, q_target: np.ndarray, dq: np.ndarray) -> None:
        q = np.asarray(q, dtype=np.float64)
        step_rad = (np.asarray(q_target, dtype=np.float64) - q) / SUBSTEPS  # (7,) per substep
        dq_rad_s = np.asarray(dq, dtype=np.float64).tolist()
        # PyBullet's motor compares its target with the joint position at the *start* of the
        # physics step and adds the feed-forward velocity on top, so the reference of substep k
        # is where the arm should be now (k = 0..N-1), not where it should be after the step;
        # a target one substep ahead plus ``dq`` would move the arm N+1 substeps per period (+8 %).
        for k in range(SUBSTEPS):
            self._set_arm_motors(targetPositions=(q + step_rad * k).tolist(), targetVelocities=dq_rad_s)
            self._step_simulation()

    def _engine_hold(self) -> None:
        self._hold_at(self._engine_joint_pos())

    def _engine_joint_pos(self) -> np.ndarray:
        states = self._get_arm_states()
        return np.array([s[0] for s in states], dtype=np.float64)

    def _engine_render(self) -> np.ndarray:
        assert self._renderer is not None
        return self._renderer.render()

    def _engine_ee_pos(self) -> np.ndarray:
        return np.array(self._pb.getLinkState(self._robot, self._ee_link, computeForwardKinematics=True)[4])

    def _engine_cube_pos(self) -> np.ndarray | None:
        if self._cube is None:
            return None
        pos_m, _quat_xyzw = self._pb.getBasePositionAndOrientation(self._cube)
        return np.array(pos_m, dtype=np.float64)

    def engine_info(self) -> dict[str, Any]:
        return {
            "engine": "pybullet",
            "pybullet_version": importlib.metadata.version("pybullet"),
            "renderer": self.renderer_used,
            "renderer_requested": self.renderer_requested,
            "render_meshes": "collision",
            "timestep_s": TIMESTEP_S,
            "substeps": SUBSTEPS,
            "solver_iterations": SOLVER_ITERATIONS,
            "position_gain": POSITION_GAIN,
            "velocity_gain": VELOCITY_GAIN,
        }

    # -- cross-check helpers (tests, diagnostics) -------------------------------------------

    def link_frame_positions(self, link_names: list[str]) -> np.ndarray:
        """World positions (N, 3) of the named links' URDF frames (not their centres of mass).

        This is ``getLinkState(...)[4]`` (worldLinkFramePosition) with forward
        kinematics recomputed from the current joint states, the frame Pinocchio
        calls by the same link name.
        """
        self._require_connected()
        out = np.empty((len(link_names), 3))
        for i, name in enumerate(link_names):
            if name not in self._link_index:
                raise ValueError(f"unknown Panda link {name!r}: expected one of {sorted(self._link_index)}")
            link = self._link_index[name]
            if link == -1:  # the base: its URDF frame from its centre-of-mass pose
                oMcom = self._pb.getBasePositionAndOrientation(self._robot)
                comMo = self._pb.invertTransform(self._base_inertial_pos_m, self._base_inertial_quat_xyzw)
                out[i] = self._pb.multiplyTransforms(*oMcom, *comMo)[0]
            else:
                out[i] = self._pb.getLinkState(self._robot, link, computeForwardKinematics=True)[4]
        return out

    def set_joint_pos(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (7,) at rest and hold it there (no physics step); for cross-checks."""
        self._require_connected()
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (len(self._arm_joints),) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint_pos must be finite with shape (7,), got shape {q.shape}")
        self._set_joints(q)
        self._hold_at(q)
