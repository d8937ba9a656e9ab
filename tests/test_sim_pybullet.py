"""The PyBullet sim (``simreal.sim.PyBulletBridge``) against Pinocchio, the controller and the camera model.

Stated tolerances, and what was measured when they were set (1/120 s physics, 12 substeps):

- FK: PyBullet link frames vs Pinocchio frames, 1 mm on 120 random configurations (measured ~1e-6 m).
- Tracking: a commanded EE velocity held for 10 control steps (1 s) moves the true EE by v*t
  within 3 % of |v t| + 0.3 mm (measured: 0.03 m/s along +x gives 29.96 mm for 30 mm, 0.1 mm
  off; 0.05 m/s on all three axes is off by 1.1 mm of 87 mm, which the kinematic QP alone also
  shows), and the gripper stays within 0.5 degree of pointing down (measured 0.003 degree).
- Reset: the true EE within 1 mm of the requested start (measured ~1 um).
- Camera: the red-cube centroid within 3 px of ``CameraSpec.project`` of the cube centre.
"""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from simreal import scene, tasks
from simreal.kinematics import panda_kinematics
from simreal.real_bridge.bridge import ACTION_EE_VEL, OBS_IMAGE, OBS_JOINT_POS
from simreal.real_bridge.safety import SafetyLayer
from simreal.sim import SUBSTEPS, TIMESTEP_S, PyBulletBridge
from simreal.sim import _assets, _render
from simreal.tasks import CTRL_DT_S

KIN = panda_kinematics()
CHECK_FRAMES = [f"panda_link{i}" for i in range(0, 8)] + ["panda_hand", "panda_leftfinger", scene.EE_FRAME]


@pytest.fixture(scope="module")
def bridges():
    """One connected bridge per task, shared by the read-mostly tests (each test resets what it uses)."""
    out = {name: PyBulletBridge(tasks.get_task(name)) for name in tasks.TASK_NAMES}
    for b in out.values():
        b.connect()
    yield out
    for b in out.values():
        b.disconnect()


def _state(task: tasks.TaskSpec, seed: int) -> tasks.InitialState:
    return task.sample_initial_state(np.random.default_rng(seed))


def _step(bridge: PyBulletBridge, v_m_s) -> None:
    bridge.send_action({ACTION_EE_VEL: np.asarray(v_m_s, dtype=np.float64)})


# -- kinematics ---------------------------------------------------------------------------


def test_link_frames_match_pinocchio_fk_on_random_configurations(bridges):
    b = bridges["reach"]
    rng = np.random.default_rng(0)
    worst_m = 0.0
    for _ in range(120):
        q = rng.uniform(KIN.q_lo, KIN.q_hi)
        b.set_joint_pos(q)
        np.testing.assert_allclose(b.read_joint_pos(), q, atol=1e-12)
        pb_frames = b.link_frame_positions(CHECK_FRAMES)  # (N, 3)
        pin_frames = KIN.frame_positions(q, CHECK_FRAMES)  # (N, 3)
        worst_m = max(worst_m, float(np.max(np.linalg.norm(pb_frames - pin_frames, axis=1))))
        np.testing.assert_allclose(b._engine_ee_pos(), KIN.ee_pos(q), atol=1e-3)
    assert worst_m < 1e-3, f"PyBullet vs Pinocchio frames differ by {worst_m * 1e3:.3f} mm"


def test_unknown_link_name_is_a_clear_error(bridges):
    with pytest.raises(ValueError, match="unknown Panda link 'panda_link9'"):
        bridges["reach"].link_frame_positions(["panda_link9"])


# -- reset -------------------------------------------------------------------------------


@pytest.mark.parametrize("task_name", tasks.TASK_NAMES)
def test_reset_places_ee_cube_and_goal(bridges, task_name):
    b, task = bridges[task_name], tasks.get_task(task_name)
    for seed in range(5):
        state = _state(task, seed)
        b.reset_scene(state)
        gt = b.ground_truth()
        err_m = np.linalg.norm(gt["ee_pos_true"] - state.ee_pos_m)
        assert err_m < 1e-3, f"{task_name} seed {seed}: EE {err_m * 1e3:.3f} mm from the requested start"
        np.testing.assert_allclose(b.kin.ee_pos(b.read_joint_pos()), gt["ee_pos_true"], atol=1e-6)
        if task.has_cube:
            np.testing.assert_allclose(gt["cube_pos_true"], state.cube_pos_m, atol=1e-9)
        else:
            # reach: the cube rests parked out of view (and is not in the image: see the render test)
            np.testing.assert_allclose(gt["cube_pos_true"], scene.CUBE_PARKED_POS_M, atol=1e-9)
    if task_name == "push":
        marker_pos_m, _ = b._pb.getBasePositionAndOrientation(b._goal_marker)
        np.testing.assert_allclose(marker_pos_m[:2], state.goal_pos_m[:2], atol=1e-9)
    else:
        assert b._goal_marker is None


def test_cube_task_reset_without_cube_is_a_clear_error(bridges):
    state = _state(tasks.POSITION, 0)
    bad = tasks.InitialState(state.ee_pos_m, state.goal_pos_m, None)
    with pytest.raises(ValueError, match="needs state.cube_pos_m"):
        bridges["position"].reset_scene(bad)


# -- control -------------------------------------------------------------------------------


def _tilt_deg(q: np.ndarray) -> float:
    """Angle between the held gripper-down orientation and the EE orientation at ``q``."""
    oMee = KIN.oMee(q)
    return float(np.degrees(np.linalg.norm(pin.log3(KIN.oRee_down.T @ oMee.rotation))))


@pytest.mark.parametrize(
    "start_m, v_m_s",
    [
        ((0.45, 0.00, 0.20), (0.03, 0.0, 0.0)),
        ((0.50, 0.05, 0.18), (0.0, -0.05, 0.0)),
        ((0.50, 0.00, 0.20), (0.0, 0.0, -0.05)),
        ((0.40, -0.10, 0.15), (0.05, 0.05, 0.05)),
    ],
)
def test_controller_tracks_commanded_ee_velocity(bridges, start_m, v_m_s):
    b, n_steps = bridges["reach"], 10
    b.reset_scene(tasks.InitialState(np.array(start_m), np.array(tasks.REACH.goal_pos_m), None))
    p0_m = b.ground_truth()["ee_pos_true"]
    for _ in range(n_steps):
        _step(b, v_m_s)
    disp_m = b.ground_truth()["ee_pos_true"] - p0_m
    want_m = np.asarray(v_m_s) * n_steps * CTRL_DT_S
    err_m = float(np.linalg.norm(disp_m - want_m))
    tol_m = 0.03 * float(np.linalg.norm(want_m)) + 3e-4
    assert err_m < tol_m, f"moved {np.round(disp_m * 1e3, 2)} mm, commanded {np.round(want_m * 1e3, 2)} mm"
    assert _tilt_deg(b.read_joint_pos()) < 0.5


def test_zero_command_and_stop_hold_the_arm_against_gravity(bridges):
    """5 s of zero command: the arm sags by under 0.5 mm (measured <= 0.2 mm; the QP alone drifts 0.07 mm)."""
    b = bridges["reach"]
    for seed in (3, 4):
        b.reset_scene(_state(tasks.REACH, seed))
        p0_m = b.ground_truth()["ee_pos_true"]
        for _ in range(50):
            _step(b, np.zeros(3))
        drift_m = np.linalg.norm(b.ground_truth()["ee_pos_true"] - p0_m)
        assert drift_m < 5e-4, f"seed {seed}: EE drifted {drift_m * 1e3:.2f} mm under zero command"
    _step(b, (0.05, 0.0, 0.0))
    b.stop()
    q_stop = b.read_joint_pos()
    b._engine_track(q_stop, q_stop, np.zeros(7))  # one period of physics with the hold targets
    assert np.max(np.abs(b.read_joint_pos() - q_stop)) < 2e-3


def test_pushing_the_cube_moves_it_forward_and_keeps_it_flat():
    task = tasks.PUSH
    with PyBulletBridge(task) as b:
        b.reset_scene(tasks.InitialState(np.array([0.42, 0.0, task.plane_z_m]), np.array(task.goal_pos_m), np.array([0.48, 0.0, 0.02])))
        for _ in range(25):
            ee_m = b.kin.ee_pos(b.read_joint_pos())
            _step(b, task.action_to_ee_vel(np.array([1.0, 0.0]), ee_m))
        cube_m = b.ground_truth()["cube_pos_true"]
        _, cube_quat_xyzw = b._pb.getBasePositionAndOrientation(b._cube)
        roll_rad, pitch_rad, _ = b._pb.getEulerFromQuaternion(cube_quat_xyzw)
    assert cube_m[0] > 0.48 + 0.04, f"cube not pushed forward: {cube_m}"
    assert abs(cube_m[2] - scene.CUBE_HALF_SIZE_M) < 1e-3, f"cube left the table plane: z = {cube_m[2]:.4f} m"
    assert max(abs(roll_rad), abs(pitch_rad)) < np.radians(2.0)


def test_safety_layer_keeps_the_sim_ee_inside_the_safety_box():
    """Full speed into the box wall for 4 s: the guard plus the engine's tracking keep the true EE inside."""
    task = tasks.REACH
    lo_m, hi_m = task.safety_box_m()
    with SafetyLayer(PyBulletBridge(task), lo_m, hi_m) as safe:
        safe.reset_scene(tasks.InitialState(np.array([0.55, 0.0, 0.2]), np.array(task.goal_pos_m), None))
        worst_out_m = 0.0
        for _ in range(40):
            safe.send_action({ACTION_EE_VEL: np.array([0.05, 0.05, 0.05])})
            p_m = safe.ground_truth()["ee_pos_true"]
            worst_out_m = max(worst_out_m, float(np.max(np.maximum(p_m - hi_m, lo_m - p_m))))
        assert safe.events["box_clamp"] > 0
    assert worst_out_m <= 0.0, f"EE left the safety box by {worst_out_m * 1e3:.2f} mm"


# -- rendering -----------------------------------------------------------------------------


@pytest.mark.parametrize("task_name", tasks.TASK_NAMES)
def test_image_shape_content_and_cube_position(bridges, task_name):
    b, task = bridges[task_name], tasks.get_task(task_name)
    for seed in range(3):
        b.reset_scene(_state(task, seed))
        obs = b.get_observation()
        img = obs[OBS_IMAGE]
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        assert img.reshape(-1, 3).var(axis=0).sum() > 0, "blank image"
        assert obs[OBS_JOINT_POS].shape == (7,)
        centroid_px = tasks.cube_centroid_px(img)
        if task.has_cube:
            assert centroid_px is not None, "cube not visible"
            want_px = b.camera.project(b.ground_truth()["cube_pos_true"])
            assert np.linalg.norm(centroid_px - want_px) < 3.0, f"cube centroid {centroid_px} vs projection {want_px}"
        else:
            assert centroid_px is None, "red pixels in a scene without a cube (robot mesh colours leaking?)"


def test_background_and_goal_marker_colours(bridges):
    b = bridges["push"]
    state = _state(tasks.PUSH, 0)
    b.reset_scene(state)
    img = b.get_observation()[OBS_IMAGE]
    bg = np.round(np.asarray(scene.COLOR_BACKGROUND) * 255).astype(np.uint8)
    is_bg = np.all(img == bg, axis=-1)  # (H, W)
    assert is_bg.any(), "no background-coloured pixels beyond the table"
    assert not np.all(img == 255, axis=-1).any(), "TinyRenderer's white background was left unpainted"
    u, v = np.round(b.camera.project(np.array([*state.goal_pos_m[:2], 0.0]))).astype(int)
    r, g, bl = img[v, u].astype(int)
    assert g > r + 40 and g > bl + 40, f"goal marker pixel at (u={u}, v={v}) is {img[v, u]}, not green"


@pytest.mark.parametrize("task_name", tasks.TASK_NAMES)
def test_static_backdrop_gives_the_same_image_as_drawing_the_table(bridges, task_name):
    b, task = bridges[task_name], tasks.get_task(task_name)
    renderer = b._renderer
    for seed in range(4):
        rng = np.random.default_rng(seed)
        b.reset_scene(task.sample_initial_state(rng))
        for _ in range(seed):
            _step(b, task.action_to_ee_vel(rng.uniform(-1.0, 1.0, task.action_dim), b.kin.ee_pos(b.read_joint_pos())))
        composited = b.get_observation()[OBS_IMAGE]
        backdrop, renderer._backdrop_rgb = renderer._backdrop_rgb, None
        b._pb.changeVisualShape(b._table, -1, rgbaColor=[*scene.COLOR_TABLE, 1.0])
        try:
            drawn = b.get_observation()[OBS_IMAGE]
        finally:
            b._pb.changeVisualShape(b._table, -1, rgbaColor=[*scene.COLOR_TABLE, 0.0])
            renderer._backdrop_rgb = backdrop
        assert np.array_equal(composited, drawn), f"seed {seed}: {int(np.sum(np.any(composited != drawn, axis=-1)))} pixels differ"


def test_same_calls_give_identical_images_and_joints():
    def episode(bridge: PyBulletBridge, seed: int):
        rng = np.random.default_rng(seed)
        bridge.reset_scene(tasks.PUSH.sample_initial_state(rng))
        frames, joints = [], []
        for _ in range(15):
            a = rng.uniform(-1.0, 1.0, 2)
            _step(bridge, tasks.PUSH.action_to_ee_vel(a, bridge.kin.ee_pos(bridge.read_joint_pos())))
            obs = bridge.get_observation()
            frames.append(obs[OBS_IMAGE])
            joints.append(obs[OBS_JOINT_POS])
        return np.stack(frames), np.stack(joints), bridge.ground_truth()["cube_pos_true"]

    with PyBulletBridge(tasks.PUSH) as a, PyBulletBridge(tasks.PUSH) as b:
        first = episode(a, 7)
        # b gets a different history, with finger-cube and cube-table contacts ...
        b.reset_scene(tasks.InitialState(np.array([0.42, 0.0, 0.025]), np.array(tasks.PUSH.goal_pos_m), np.array([0.48, 0.0, 0.02])))
        for _ in range(15):
            _step(b, tasks.PUSH.action_to_ee_vel(np.array([1.0, 0.3]), b.kin.ee_pos(b.read_joint_pos())))
        second = episode(b, 7)  # ... and still replays a's episode bit for bit
        again = episode(a, 7)
    for x, y, z in zip(first, second, again):
        assert np.array_equal(x, y) and np.array_equal(x, z)


def test_renderer_choice_and_engine_info(bridges):
    info = bridges["reach"].engine_info()
    assert info["renderer"] == "tiny" and info["renderer_requested"] == "auto"
    assert info["timestep_s"] == TIMESTEP_S and info["substeps"] == SUBSTEPS
    assert abs(SUBSTEPS * TIMESTEP_S - CTRL_DT_S) < 1e-12
    with pytest.raises(ValueError, match="renderer must be one of"):
        PyBulletBridge(tasks.REACH, renderer="opengl")  # type: ignore[arg-type]


def test_no_working_renderer_raises_one_clear_error(monkeypatch):
    monkeypatch.setattr(_render, "probe", lambda client, kind: "simulated failure")
    bridge = PyBulletBridge(tasks.REACH, renderer="auto")
    with pytest.raises(RuntimeError, match="libegl1 libgl1-mesa-dri libegl-mesa0"):
        bridge.connect()
    assert not bridge.is_connected and bridge._pb is None


def test_egl_renderer_when_available():
    """The EGL plugin path (Mesa llvmpipe here): a sensible image with the cube where the camera model says."""
    # scripts/setup.sh installs Mesa's EGL, which the test command runs first: without it the set-up is broken.
    assert ctypes.util.find_library("EGL") is not None, "no libEGL: run bash scripts/setup.sh --test"
    bridge = PyBulletBridge(tasks.POSITION, renderer="egl")
    bridge.connect()
    with bridge:
        bridge.reset_scene(_state(tasks.POSITION, 0))
        img = bridge.get_observation()[OBS_IMAGE]
        assert bridge.engine_info()["renderer"] == "egl"
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.var() > 0
        centroid_px = tasks.cube_centroid_px(img)
        assert centroid_px is not None
        assert np.linalg.norm(centroid_px - bridge.camera.project(bridge.ground_truth()["cube_pos_true"])) < 3.0


def test_import_connect_render_and_disconnect_print_nothing():
    """PyBullet prints from C at import, connect and EGL load; none of it may reach the user's terminal."""
    code = (
        "import numpy as np\n"
        "from simreal import tasks\n"
        "from simreal.sim import PyBulletBridge\n"
        "for renderer in ('auto', 'egl'):\n"
        "    b = PyBulletBridge(tasks.PUSH, renderer=renderer)\n"
        "    try:\n"
        "        b.connect()\n"
        "    except RuntimeError:\n"
        "        continue\n"
        "    with b:\n"
        "        b.reset_scene(tasks.PUSH.sample_initial_state(np.random.default_rng(0)))\n"
        "        b.send_action({'ee_vel_m_s': np.zeros(3)})\n"
        "        b.get_observation()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == "", f"stdout={out.stdout!r} stderr={out.stderr!r}"


def test_not_connected_is_a_clear_error():
    with pytest.raises(RuntimeError, match="not connected"):
        PyBulletBridge(tasks.REACH).get_observation()


# -- assets --------------------------------------------------------------------------------


def test_light_urdf_is_cached_absolute_and_uses_collision_meshes(tmp_path, monkeypatch):
    monkeypatch.setenv("SIMREAL_CACHE_DIR", str(tmp_path))
    path = _assets.light_panda_urdf_path()
    assert os.path.dirname(path) == str(tmp_path)
    assert _assets.light_panda_urdf_path() == path
    text = open(path, encoding="utf-8").read()
    assert "package://" not in text and "meshes/visual/" not in text
    assert sorted(os.listdir(tmp_path)) == [os.path.basename(path)], "temp files left behind"
    # Kinematics and inertials are untouched: only mesh paths and colours differ.
    original = open(scene.panda_urdf_path(), encoding="utf-8").read()
    assert text.count("<joint ") == original.count("<joint ") and text.count("<inertial>") == original.count("<inertial>")
