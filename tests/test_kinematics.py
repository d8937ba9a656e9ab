"""Pinocchio kinematics checked against itself: the analytic Jacobian vs finite differences of FK."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from simreal.kinematics import panda_kinematics


def _random_configs(n: int, seed: int) -> np.ndarray:
    kin = panda_kinematics()
    rng = np.random.default_rng(seed)
    # Stay 0.05 rad inside the limits so the central differences never leave them.
    return rng.uniform(kin.q_lo + 0.05, kin.q_hi - 0.05, size=(n, 7))


@pytest.mark.parametrize("q", list(_random_configs(20, seed=0)))
def test_jacobian_matches_finite_differences(q: np.ndarray) -> None:
    """LOCAL_WORLD_ALIGNED J: linear rows = d(ee_pos)/dq, angular rows = log3(R(q+h) R(q-h)^T) / 2h (world frame)."""
    kin = panda_kinematics()
    J = kin.jacobian(q)
    assert J.shape == (6, 7)
    h = 1e-6
    J_fd = np.zeros((6, 7))
    for i in range(7):
        e = np.zeros(7)
        e[i] = h
        plus, minus = kin.oMee(q + e), kin.oMee(q - e)
        J_fd[:3, i] = (plus.translation - minus.translation) / (2 * h)
        J_fd[3:, i] = pin.log3(plus.rotation @ minus.rotation.T) / (2 * h)
    np.testing.assert_allclose(J[:3], J_fd[:3], atol=1e-6)
    np.testing.assert_allclose(J[3:], J_fd[3:], atol=1e-6)


def test_fk_and_jacobian_agree_with_separate_calls() -> None:
    kin = panda_kinematics()
    q = _random_configs(1, seed=1)[0]
    oMee, J = kin.fk_and_jacobian(q)
    np.testing.assert_allclose(oMee.translation, kin.ee_pos(q), atol=1e-12)
    np.testing.assert_allclose(oMee.rotation, kin.oMee(q).rotation, atol=1e-12)
    np.testing.assert_allclose(J, kin.jacobian(q), atol=1e-12)


# --- IK, workspace bounds and the casadi QP controller -------------------------------------

from hypothesis import example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from simreal import scene  # noqa: E402
from simreal.kinematics import CartesianController, check_reachable, workspace_bounds  # noqa: E402
from simreal.tasks import CTRL_DT_S, TASKS  # noqa: E402

DOWN = np.array([0.0, 0.0, -1.0])


@pytest.mark.parametrize("name", sorted(TASKS))
def test_task_safety_box_reachable_gripper_down(name):
    assert check_reachable(TASKS[name]) < 1e-4


def test_ik_round_trip_and_gripper_down():
    kin = panda_kinematics()
    rng = np.random.default_rng(2)
    lo, hi = TASKS["reach"].safety_box_m()
    for _ in range(20):
        p = rng.uniform(lo, hi)
        q = kin.ik(p)
        M = kin.oMee(q)
        assert np.linalg.norm(M.translation - p) < 1e-4
        assert M.rotation[:, 2] @ DOWN > np.cos(np.radians(0.5))
        assert np.all(q >= kin.q_lo) and np.all(q <= kin.q_hi)


def test_ik_unreachable_names_the_point():
    with pytest.raises(ValueError, match="unreachable"):
        panda_kinematics().ik(np.array([2.0, 0.0, 0.2]))


def test_wrong_joint_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        panda_kinematics().ee_pos(np.zeros(6))


def test_workspace_bounds_contain_area():
    for task in TASKS.values():
        b = workspace_bounds(task)
        assert np.all(b.safety_lo_m < b.area_lo_m) and np.all(b.safety_hi_m > b.area_hi_m)
        assert b.corners().shape == (8, 3)


def test_home_configuration_is_gripper_down():
    assert panda_kinematics().oMee(scene.Q_HOME).rotation[:, 2] @ DOWN > 0.999


def test_controller_holding_the_ee_on_a_face_does_not_creep_out_of_the_box():
    """An EE started on the box's floor (IK leaves it a few um outside) and driven along it for 200 steps stays
    no further outside than it started: the backtracking's slack is absolute, not added at every step (it was,
    and the EE crept out 1 um a step, 58 um after 200)."""
    kin = panda_kinematics()
    lo, hi = TASKS["reach"].safety_box_m()
    ctrl = CartesianController(kin, lo, hi)

    def outside_m(q):
        p = kin.ee_pos(q)
        return float(np.sum(np.maximum(lo - p, 0.0) + np.maximum(p - hi, 0.0)))

    q = kin.ik(lo + np.array([0.3125, 0.3125, 0.0]) * (hi - lo))
    start_outside = outside_m(q)
    worst = 0.0
    for _ in range(200):
        q, _ = ctrl.joint_targets(q, np.array([0.2890625, 0.25, 0.0]))
        worst = max(worst, outside_m(q))
    assert worst <= max(start_outside, 1e-6) + 1e-9, (worst, start_outside)


def test_controller_tracks_velocity_kinematically():
    """Integrating the QP's joint velocities moves the EE at the commanded velocity, gripper down."""
    kin = panda_kinematics()
    ctrl = CartesianController(kin, *TASKS["reach"].safety_box_m())
    q = kin.ik(np.array([0.45, -0.05, 0.18]))
    v = np.array([0.03, 0.02, -0.01])
    p0 = kin.ee_pos(q)
    for _ in range(10):
        q, _ = ctrl.joint_targets(q, v)
    disp = kin.ee_pos(q) - p0
    np.testing.assert_allclose(disp, v * 10 * CTRL_DT_S, atol=0.001)  # 1 mm over 10 steps (3.7 cm)
    assert kin.oMee(q).rotation[:, 2] @ DOWN > np.cos(np.radians(1.0))


@settings(max_examples=40, deadline=None)
@given(
    v=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    start=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
)
@example(v=[0.2890625, 0.25, 0.0], start=[0.3125, 0.3125, 0.0])  # on the floor face: crept out 1 um a step
def test_controller_respects_joint_and_box_limits(v, start):
    """Whatever is commanded (up to 20x the action scale), joint targets stay in their limits and the
    exact FK of every joint target stays in the safety box."""
    kin = panda_kinematics()
    lo, hi = TASKS["reach"].safety_box_m()
    ctrl = CartesianController(kin, lo, hi)
    q = kin.ik(lo + np.asarray(start) * (hi - lo))
    vmax = ctrl.config.velocity_fraction * kin.dq_max
    for _ in range(15):
        q_target, dq = ctrl.joint_targets(q, np.asarray(v))
        assert np.all(np.abs(dq) <= vmax + 1e-9)
        assert np.all(q_target >= kin.q_lo) and np.all(q_target <= kin.q_hi)
        q = q_target
        p = kin.ee_pos(q)
        assert np.all(p >= lo - 2e-5) and np.all(p <= hi + 2e-5), p  # IK places the start within 10 um
