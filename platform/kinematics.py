"""Pinocchio kinematics of the Panda and the casadi Cartesian-velocity QP controller.

The model is built from the same ``pybullet_data`` URDF that PyBullet and MuJoCo
load. The two finger joints are locked closed (``scene.FINGER_POS_M``), leaving
the 7 arm joints. Poses are written ``aMb`` (pose of frame b in frame a): ``oMee``
is the end effector (``scene.EE_FRAME``) in the world frame ``o``. Jacobians are
``LOCAL_WORLD_ALIGNED``: linear rows are the world-frame velocity of the EE point,
angular rows the world-frame angular velocity.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pinocchio as pin

from simreal import scene
from simreal.tasks import CTRL_DT_S, TaskSpec

N_ARM_JOINTS = 7


class PandaKinematics:
    """Forward kinematics, Jacobian and inverse kinematics of the 7-DoF Panda arm."""

    def __init__(self, urdf_path: str | None = None) -> None:
        full = pin.buildModelFromUrdf(urdf_path or scene.panda_urdf_path())
        lock_ids = [full.getJointId(n) for n in scene.FINGER_JOINT_NAMES]
        q_full = pin.neutral(full)
        for jid in lock_ids:
            q_full[full.joints[jid].idx_q] = scene.FINGER_POS_M
        self.model: pin.Model = pin.buildReducedModel(full, lock_ids, q_full)
        self.data: pin.Data = self.model.createData()
        if self.model.nq != N_ARM_JOINTS:
            raise RuntimeError(f"expected a 7-joint arm after locking the fingers, got nq={self.model.nq}")
        self.ee_frame_id = self.model.getFrameId(scene.EE_FRAME)
        self.q_lo = self.model.lowerPositionLimit.copy()
        self.q_hi = self.model.upperPositionLimit.copy()
        self.dq_max = self.model.velocityLimit.copy()
        self.oRee_down = self._gripper_down_rotation()

    def _gripper_down_rotation(self) -> np.ndarray:
        """The held EE orientation: z axis straight down, yaw as at ``scene.Q_HOME``."""
        R = self.oMee(scene.Q_HOME).rotation
        x = R[:, 0].copy()
        x[2] = 0.0
        x /= np.linalg.norm(x)
        z = np.array([0.0, 0.0, -1.0])
        y = np.cross(z, x)
        return np.stack([x, y, z], axis=1)

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (N_ARM_JOINTS,):
            raise ValueError(f"joint_pos must have shape (7,), got {q.shape}")
        return q

    def oMee(self, q: np.ndarray) -> pin.SE3:
        """Forward kinematics: the EE pose in the world frame for arm joints ``q`` (7,)."""
        q = self._check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.ee_frame_id].copy()

    def ee_pos(self, q: np.ndarray) -> np.ndarray:
        """EE position (3,) in the world frame, metres."""
        return self.oMee(q).translation.copy()

    def frame_positions(self, q: np.ndarray, frame_names: list[str]) -> np.ndarray:
        """World positions (N, 3) of the named frames (links or joints), for cross-checks with the engines."""
        q = self._check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.stack([self.data.oMf[self.model.getFrameId(n)].translation.copy() for n in frame_names])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """EE Jacobian (6, 7) in LOCAL_WORLD_ALIGNED: rows 0-2 linear, 3-5 angular."""
        q = self._check_q(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)

    def fk_and_jacobian(self, q: np.ndarray) -> tuple[pin.SE3, np.ndarray]:
        """``(oMee, J)`` in one pass; J is LOCAL_WORLD_ALIGNED (6, 7)."""
        q = self._check_q(q)
        J = pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
        # computeFrameJacobian runs forwardKinematics; update the frame placement from it.
        oMee = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id).copy()
        return oMee, J

    def ik(
        self,
        ee_pos_m: np.ndarray,
        q_seed: np.ndarray | None = None,
        oRee: np.ndarray | None = None,
        tol_m: float = 1e-5,
        max_iters: int = 200,
    ) -> np.ndarray:
        """Damped least-squares IK for an EE position with the gripper-down orientation.

        Returns joint angles (7,) within the joint limits. Raises ValueError when
        the target is not reached within 1 mm (unreachable).
        """
        target = pin.SE3(self.oRee_down if oRee is None else oRee, np.asarray(ee_pos_m, dtype=np.float64))
        q = np.array(scene.Q_HOME if q_seed is None else q_seed, dtype=np.float64)
        err = np.inf
        for _ in range(max_iters):
            oMee, J = self.fk_and_jacobian(q)
            e = np.concatenate([target.translation - oMee.translation, pin.log3(target.rotation @ oMee.rotation.T)])
            err = float(np.linalg.norm(e[:3]))
            if err < tol_m and np.linalg.norm(e[3:]) < 1e-4:
                break
            JJt = J @ J.T + 1e-6 * np.eye(6)
            dq = J.T @ np.linalg.solve(JJt, e)
            # A weak pull toward the home posture in the null space keeps solutions consistent.
            N = np.eye(N_ARM_JOINTS) - np.linalg.pinv(J) @ J
            dq += N @ (0.1 * (scene.Q_HOME - q))
            q = np.clip(q + dq, self.q_lo, self.q_hi)
        if err > 1e-3:
            raise ValueError(f"IK: EE position {np.round(ee_pos_m, 4).tolist()} is unreachable (error {err * 1000:.1f} mm)")
        return q


@functools.lru_cache(maxsize=1)
def panda_kinematics() -> PandaKinematics:
    """A process-wide shared kinematics model (read-only use; each call site owns no state)."""
    return PandaKinematics()


@dataclasses.dataclass(frozen=True)
class WorkspaceBounds:
    """A task's motion area (the out-of-area rule) and its safety box (the SafetyLayer's limit)."""

    area_lo_m: np.ndarray
    area_hi_m: np.ndarray
    safety_lo_m: np.ndarray
    safety_hi_m: np.ndarray

    def corners(self, which: str = "safety") -> np.ndarray:
        """The 8 corners (8, 3) of the area or the safety box."""
        lo, hi = (self.safety_lo_m, self.safety_hi_m) if which == "safety" else (self.area_lo_m, self.area_hi_m)
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def workspace_bounds(task: TaskSpec) -> WorkspaceBounds:
    """The motion area and safety box of ``task``, both in the world frame."""
    lo, hi = task.safety_box_m()
    return WorkspaceBounds(np.asarray(task.area_lo_m, float), np.asarray(task.area_hi_m, float), lo, hi)


def check_reachable(task: TaskSpec, kin: PandaKinematics | None = None, points_per_axis: int = 3) -> float:
    """Verify with IK that the whole safety box of ``task`` is reachable gripper-down.

    Solves IK on a grid of ``points_per_axis``^3 points spanning the safety box
    (corners included) and returns the worst position error in metres. Raises
    ValueError naming the first unreachable point.
    """
    kin = kin or panda_kinematics()
    b = workspace_bounds(task)
    axes = [np.linspace(b.safety_lo_m[i], b.safety_hi_m[i], points_per_axis) for i in range(3)]
    worst = 0.0
    for x in axes[0]:
        for y in axes[1]:
            for z in axes[2]:
                p = np.array([x, y, z])
                q = kin.ik(p)
                worst = max(worst, float(np.linalg.norm(kin.ee_pos(q) - p)))
    return worst


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Weights and limits of the Cartesian-velocity QP."""

    w_rot: float = 0.3
    """Weight of the orientation-hold term relative to the EE velocity term."""
    rot_gain: float = 0.5
    """Fraction of the orientation error corrected per control step."""
    w_posture: float = 1e-5
    """Weight of the null-space pull toward ``scene.Q_HOME``."""
    posture_gain: float = 0.5
    w_damping: float = 1e-6
    """Tikhonov damping on joint velocities (regularises singular configurations)."""
    joint_margin_rad: float = 0.05
    """Joint targets stay this far inside the URDF limits."""
    velocity_fraction: float = 0.5
    """Joint speeds are limited to this fraction of the URDF velocity limits."""


class CartesianController:
    """Turns a commanded EE velocity into joint targets by solving a small QP with casadi (DAQP).

    Each control step solves, over joint velocities dq (7,):

        min  ||J_p dq - v_cmd||^2 + w_rot ||J_w dq - w_hold||^2
             + w_posture ||dq - k (q_home - q)||^2 + w_damping ||dq||^2
        s.t. q_lo + m <= q + dq * ctrl_dt <= q_hi - m           (joint position limits)
             |dq| <= velocity_fraction * dq_max                  (joint velocity limits)
             box_lo <= p + J_p dq * ctrl_dt <= box_hi            (safety box, linearised)

    where ``w_hold`` rotates the gripper back to pointing down. Bounds that the
    current state already violates are relaxed to "no further out", so the QP is
    always feasible (dq = 0 is admissible). The joint target is ``q + dq * ctrl_dt``.
    """

    def __init__(
        self,
        kin: PandaKinematics | None = None,
        box_lo_m: np.ndarray | None = None,
        box_hi_m: np.ndarray | None = None,
        config: ControllerConfig = ControllerConfig(),
        ctrl_dt_s: float = CTRL_DT_S,
    ) -> None:
        import casadi

        self.kin = kin or panda_kinematics()
        self.config = config
        self.ctrl_dt_s = ctrl_dt_s
        self.box_lo_m = None if box_lo_m is None else np.asarray(box_lo_m, float)
        self.box_hi_m = None if box_hi_m is None else np.asarray(box_hi_m, float)
        n = N_ARM_JOINTS
        self._solver = casadi.conic(
            "cartesian_qp",
            "daqp",
            {"h": casadi.Sparsity.dense(n, n), "a": casadi.Sparsity.dense(3, n)},
            {"error_on_fail": False},
        )
        self.last_status: str = ""

    def solve(self, q: np.ndarray, ee_vel_cmd_m_s: np.ndarray) -> np.ndarray:
        """Joint velocities dq (7,) rad/s that best realise ``ee_vel_cmd_m_s`` (3,) under the constraints."""
        cfg, dt, kin = self.config, self.ctrl_dt_s, self.kin
        q = np.asarray(q, dtype=np.float64)
        v = np.asarray(ee_vel_cmd_m_s, dtype=np.float64)
        oMee, J = kin.fk_and_jacobian(q)
        Jp, Jw = J[:3], J[3:]
        w_hold = cfg.rot_gain * pin.log3(kin.oRee_down @ oMee.rotation.T) / dt
        dq_post = cfg.posture_gain * (scene.Q_HOME - q)
        n = N_ARM_JOINTS
        H = Jp.T @ Jp + cfg.w_rot * Jw.T @ Jw + (cfg.w_posture + cfg.w_damping) * np.eye(n)
        g = -(Jp.T @ v + cfg.w_rot * Jw.T @ w_hold + cfg.w_posture * dq_post)
        vmax = cfg.velocity_fraction * kin.dq_max
        lbx = np.maximum(-vmax, np.minimum((kin.q_lo + cfg.joint_margin_rad - q) / dt, 0.0))
        ubx = np.minimum(vmax, np.maximum((kin.q_hi - cfg.joint_margin_rad - q) / dt, 0.0))
        p = oMee.translation
        if self.box_lo_m is not None:
            lba = np.minimum(self.box_lo_m - p, 0.0) / dt
            uba = np.maximum(self.box_hi_m - p, 0.0) / dt
        else:
            lba, uba = np.full(3, -np.inf), np.full(3, np.inf)
        # 2 * (0.5 x'Hx + g'x): casadi minimises 0.5 x'Hx + g'x.
        sol = self._solver(h=2.0 * H, g=2.0 * g, a=Jp, lbx=lbx, ubx=ubx, lba=lba, uba=uba)
        self.last_status = self._solver.stats().get("return_status", "")
        dq = np.asarray(sol["x"], dtype=np.float64).reshape(n)
        if not np.all(np.isfinite(dq)):
            return np.zeros(n)
        dq = np.clip(dq, lbx, ubx)
        if self.box_lo_m is not None:
            dq = self._backtrack_into_box(q, dq, p)
        return dq

    def _backtrack_into_box(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Shrink ``dq`` until the exact FK of ``q + dq * dt`` is no further outside the box than ``p``.

        The QP's box constraint is linearised; on large steps the second-order term
        can carry the EE a few millimetres past it, which this check removes. The slack
        is absolute (1 um outside the box in all), not per step: a per-step slack let an
        EE held on a face creep out by 1 um a step (58 um after 200 steps).
        """
        def violation(x: np.ndarray) -> float:
            return float(np.sum(np.maximum(self.box_lo_m - x, 0.0) + np.maximum(x - self.box_hi_m, 0.0)))

        allowed = max(violation(p), 1e-6)
        scale = 1.0
        for _ in range(12):
            if violation(self.kin.ee_pos(q + scale * dq * self.ctrl_dt_s)) <= allowed:
                return scale * dq
            scale *= 0.5
        return np.zeros_like(dq)

    def joint_targets(self, q: np.ndarray, ee_vel_cmd_m_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_target, dq)``: the joint position to reach after one control period, and the joint velocity."""
        dq = self.solve(q, ee_vel_cmd_m_s)
        return np.asarray(q, float) + dq * self.ctrl_dt_s, dq
