"""MuJoCo reality (``MujocoBridge``) checked against Pinocchio, the camera model, itself, and the watchdog."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest

from simreal import scene, tasks
from simreal.kinematics import panda_kinematics
from simreal.real_bridge import MujocoBridge, SafetyLayer
from simreal.real_bridge.bridge import ACTION_EE_VEL
from simreal.real_bridge._mj_render import egl_error_message
from simreal.tasks import InitialState

LINKS = [f"panda_link{i}" for i in range(2, 8)] + [scene.EE_FRAME]


def _state(ee_pos_m, task=tasks.REACH, cube_xy=None) -> InitialState:
    cube = None if cube_xy is None else np.array([cube_xy[0], cube_xy[1], scene.TABLE_TOP_Z_M + scene.CUBE_HALF_SIZE_M])
    goal = np.asarray(task.goal_pos_m if task.goal_pos_m is not None else (0.5, 0.0, 0.1), float)
    return InitialState(ee_pos_m=np.asarray(ee_pos_m, float), goal_pos_m=goal, cube_pos_m=cube)


@pytest.fixture(scope="module")
def bridges():
    """Connected bridges by (task, gap), built once for the module."""
    made: dict[tuple[str, str], MujocoBridge] = {}

    def get(task: str, gap: str) -> MujocoBridge:
        if (task, gap) not in made:
            b = MujocoBridge(tasks.get_task(task), gap=gap)
            b.connect()
            made[(task, gap)] = b
        return made[(task, gap)]

    yield get
    for b in made.values():
        b.disconnect()


# -- kinematics: one URDF, two libraries ----------------------------------------------------


def test_fk_matches_pinocchio_on_random_configurations():
    """MuJoCo body positions == Pinocchio frame positions within 1 mm, on 200 configurations inside the limits."""
    kin = panda_kinematics()
    bridge = MujocoBridge(tasks.REACH, gap="none")
    m, d = bridge.model, mujoco.MjData(bridge.model)
    body_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in LINKS]
    assert min(body_ids) >= 0
    rng = np.random.default_rng(0)
    worst = 0.0
    for q in rng.uniform(kin.q_lo, kin.q_hi, size=(200, 7)):
        d.qpos[bridge.layout.arm_qpos_adr] = q
        d.qpos[bridge.layout.finger_qpos_adr] = scene.FINGER_POS_M
        mujoco.mj_kinematics(m, d)
        pin_pos = kin.frame_positions(q, LINKS)  # (N, 3)
        worst = max(worst, float(np.abs(d.xpos[body_ids] - pin_pos).max()))
        np.testing.assert_allclose(d.xpos[bridge.layout.ee_body], kin.ee_pos(q), atol=1e-3)
    assert worst < 1e-3, f"worst MuJoCo-Pinocchio link position difference {worst * 1e3:.3f} mm"


def test_camera_pose_matches_camera_spec():
    """The MuJoCo camera sits at the eye and looks along CameraSpec's forward axis, +y = -down (gap none)."""
    bridge = MujocoBridge(tasks.REACH, gap="none")
    m, d = bridge.model, bridge.data
    cam = tasks.REACH.camera
    R = d.cam_xmat[bridge.layout.camera_id].reshape(3, 3)
    np.testing.assert_allclose(d.cam_xpos[bridge.layout.camera_id], cam.eye_pos_m, atol=1e-9)
    np.testing.assert_allclose(R, cam.oRcam() @ np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    assert m.cam_fovy[bridge.layout.camera_id] == pytest.approx(cam.fovy_deg)


# -- control --------------------------------------------------------------------------------


def test_controller_tracks_commanded_velocity(bridges):
    """+x at 0.03 m/s for 10 steps (30 mm): within 1 mm along x, 0.5 mm across, gripper still down (gap none)."""
    b = bridges("reach", "none")
    kin = b.kin
    b.reset_scene(_state((0.45, 0.0, 0.20)))
    p0 = b.ground_truth()["ee_pos_true"]
    v = np.array([0.03, 0.0, 0.0])
    for k in range(10):
        b.send_action({ACTION_EE_VEL: v})
        p = b.ground_truth()["ee_pos_true"]
        assert np.linalg.norm(p - (p0 + v * b.ctrl_dt_s * (k + 1))) < 0.5e-3, f"step {k}: off the ramp"
    d = b.ground_truth()["ee_pos_true"] - p0
    assert abs(d[0] - 0.03) < 1e-3, f"x displacement {d[0] * 1e3:.2f} mm, commanded 30 mm"
    assert np.all(np.abs(d[1:]) < 0.5e-3), f"cross-axis drift {d[1:] * 1e3} mm"
    R = kin.oMee(b.read_joint_pos()).rotation
    tilt_deg = np.degrees(np.arccos(np.clip(-R[2, 2], -1.0, 1.0)))
    assert tilt_deg < 0.5, f"gripper tilted {tilt_deg:.2f} deg from straight down"
    # Measured (FK on measured joints) and engine ground truth agree: same URDF, same frame.
    np.testing.assert_allclose(kin.ee_pos(b.read_joint_pos()), b.ground_truth()["ee_pos_true"], atol=1e-6)


def test_latency_delays_motion_by_whole_steps():
    """latency_steps=2: the first two commands move nothing; the motion then arrives at full speed."""
    from simreal.real_bridge import GapSpec

    b = MujocoBridge(tasks.REACH, gap=GapSpec(name="latency", latency_steps=2))
    with b:
        b.reset_scene(_state((0.45, 0.0, 0.20)))
        p0 = b.ground_truth()["ee_pos_true"]
        xs = []
        for _ in range(6):
            b.send_action({ACTION_EE_VEL: np.array([0.03, 0.0, 0.0])})
            xs.append(b.ground_truth()["ee_pos_true"][0] - p0[0])
    assert abs(xs[0]) < 1e-4 and abs(xs[1]) < 1e-4, xs
    assert xs[5] == pytest.approx(0.012, abs=1e-3), xs  # 4 moving steps x 3 mm


def test_timestep_must_divide_the_control_period():
    with pytest.raises(ValueError, match="timestep_s"):
        MujocoBridge(tasks.REACH, gap="none", timestep_s=0.003)


# -- images ---------------------------------------------------------------------------------


@pytest.mark.parametrize("gap", ["none", "default"])
@pytest.mark.parametrize("task", ["position", "push"])
def test_image_shows_cube_where_the_camera_projects_it(bridges, task, gap):
    b = bridges(task, gap)
    spec = tasks.get_task(task)
    rng = np.random.default_rng(1)
    for _ in range(3):
        state = spec.sample_initial_state(rng)
        if task == "position":  # its EE starts right above the cube; move it aside so the gripper cannot hide it
            state = dataclasses.replace(state, ee_pos_m=state.ee_pos_m + np.array([-0.08, 0.08, 0.0]))
        b.reset_scene(state)
        img = b.get_observation()["image"]
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        assert img.std() > 10, "blank image"
        centroid = tasks.cube_centroid_px(img)
        assert centroid is not None, "cube not segmented"
        expected = spec.camera.project(b.ground_truth()["cube_pos_true"])
        assert np.linalg.norm(centroid - expected) < 3.0, f"centroid {centroid} vs projection {expected}"


def test_reach_parks_the_cube_out_of_view_and_only_push_draws_the_goal(bridges):
    reach = bridges("reach", "hard")
    reach.reset_scene(tasks.REACH.sample_initial_state(np.random.default_rng(0)))
    np.testing.assert_allclose(reach.ground_truth()["cube_pos_true"], scene.CUBE_PARKED_POS_M, atol=1e-6)
    assert tasks.cube_centroid_px(reach.get_observation()["image"]) is None

    def green_pixels(img: np.ndarray) -> int:
        r, g, b_ = (img[..., i].astype(int) for i in range(3))
        return int(np.sum((g > 120) & (g > r + 50) & (g > b_ + 50)))

    for name, expect_goal in (("push", True), ("position", False)):
        b = bridges(name, "none")
        b.reset_scene(tasks.get_task(name).sample_initial_state(np.random.default_rng(0)))
        n = green_pixels(b.get_observation()["image"])
        assert (n >= 5) == expect_goal, f"{name}: {n} green goal pixels"


# -- determinism ------------------------------------------------------------------------------


def _episode(bridge: MujocoBridge, seed: int, n_steps: int = 6):
    task = bridge.task
    bridge.set_noise_seed(seed)
    bridge.reset_scene(task.sample_initial_state(np.random.default_rng(seed)))
    rng = np.random.default_rng(seed + 1000)
    images, joints = [bridge.get_observation()["image"]], [bridge.read_joint_pos()]
    for _ in range(n_steps):
        ee = bridge.kin.ee_pos(bridge.read_joint_pos())
        bridge.send_action({ACTION_EE_VEL: task.action_to_ee_vel(rng.uniform(-1, 1, task.action_dim), ee)})
        obs = bridge.get_observation()
        images.append(obs["image"])
        joints.append(obs["joint_pos"])
    return np.stack(images), np.stack(joints), bridge.ground_truth()["cube_pos_true"]


def test_same_seed_same_episode(bridges):
    """Two bridges, and one bridge run twice: same gap seed and noise seed give bit-identical episodes."""
    a = bridges("push", "default")
    b = MujocoBridge(tasks.PUSH, gap="default")
    with b:
        ia, ja, ca = _episode(a, 7)
        ib, jb, cb = _episode(b, 7)
        ia2, ja2, _ = _episode(a, 7)
    np.testing.assert_array_equal(ia, ib)
    np.testing.assert_array_equal(ja, jb)
    np.testing.assert_array_equal(ca, cb)
    np.testing.assert_array_equal(ia, ia2)
    np.testing.assert_array_equal(ja, ja2)
    ic, _, _ = _episode(a, 8)
    assert not np.array_equal(ia[0], ic[0]), "a different seed should give different sensor noise"


def test_gap_seed_selects_a_different_world():
    a = MujocoBridge(tasks.PUSH, gap="default", gap_seed=0)
    b = MujocoBridge(tasks.PUSH, gap="default", gap_seed=1)
    assert not a.gap_sample.equals(b.gap_sample)
    assert not np.array_equal(a.model.dof_damping, b.model.dof_damping)


def test_engine_info_is_json_and_names_the_renderer(bridges):
    info = bridges("reach", "default").engine_info()
    json.dumps(info)
    assert info["substeps"] * info["timestep_s"] == pytest.approx(tasks.CTRL_DT_S)
    assert "egl" in info["renderer"].lower()
    assert info["gap"]["name"] == "default" and "joint_damping_factor" in info["gap_sample"]


# -- the velocity interface and the watchdog ----------------------------------------------------


def _drift_after_one_command(watchdog_timeout_s: float) -> tuple[float, float, float, dict]:
    """After a single 0.03 m/s command in real time: EE x displacement (m) at 0.5 s and 1.0 s of wall clock,
    the simulated seconds between those two readings, and the safety layer's events."""
    task = tasks.REACH
    bridge = MujocoBridge(task, gap="none", real_time=True)
    safety = SafetyLayer(bridge, *task.safety_box_m(), watchdog_timeout_s=watchdog_timeout_s)
    with safety:
        safety.reset_scene(_state((0.45, 0.0, 0.20)))
        x0 = safety.ground_truth()["ee_pos_true"][0]
        t0 = time.monotonic()
        safety.send_action({ACTION_EE_VEL: np.array([0.03, 0.0, 0.0])})
        time.sleep(max(0.0, 0.5 - (time.monotonic() - t0)))
        x_half, sim_half = safety.ground_truth()["ee_pos_true"][0] - x0, bridge.sim_time_s
        time.sleep(max(0.0, 1.0 - (time.monotonic() - t0)))
        x_one, sim_one = safety.ground_truth()["ee_pos_true"][0] - x0, bridge.sim_time_s
        events = dict(safety.events)
    return x_half, x_one, sim_one - sim_half, events


def test_watchdog_stops_a_real_time_arm_when_commands_stop():
    """With the watchdog the arm stops within ~timeout; without it, the held velocity keeps it drifting.

    Drift is compared with the *simulated* time that passed, so a loaded machine
    (physics thread behind the wall clock) cannot fake either result.
    """
    x_half, x_one, dsim_s, events = _drift_after_one_command(watchdog_timeout_s=0.2)
    assert events.get("watchdog_stop", 0) == 1
    assert dsim_s > 0.2, f"physics advanced only {dsim_s:.2f} s in 0.5 s of wall clock"
    assert x_half < 0.03 * 0.5, f"moved {x_half * 1e3:.1f} mm in 0.5 s: the watchdog did not stop it"
    assert abs(x_one - x_half) < 0.5e-3, f"still moving after the stop: {(x_one - x_half) * 1e3:.2f} mm"

    x_half, x_one, dsim_s, events = _drift_after_one_command(watchdog_timeout_s=1e6)  # watchdog effectively off
    assert events.get("watchdog_stop", 0) == 0
    assert dsim_s > 0.2, f"physics advanced only {dsim_s:.2f} s in 0.5 s of wall clock"
    assert x_one - x_half > 0.6 * 0.03 * dsim_s, f"only {(x_one - x_half) * 1e3:.1f} mm in {dsim_s:.2f} s"


def test_stop_zeroes_the_held_velocity():
    bridge = MujocoBridge(tasks.REACH, gap="none", real_time=True)
    with bridge:
        bridge.reset_scene(_state((0.45, 0.0, 0.20)))
        bridge.send_action({ACTION_EE_VEL: np.array([0.0, 0.03, 0.0])})
        bridge.stop()
        time.sleep(0.1)  # let the stop take hold (the arm decelerates within a few substeps)
        y0 = bridge.ground_truth()["ee_pos_true"][1]
        time.sleep(0.3)
        assert abs(bridge.ground_truth()["ee_pos_true"][1] - y0) < 0.3e-3


# -- a renderer that cannot start --------------------------------------------------------------


def test_egl_failure_is_one_clear_runtime_error(tmp_path):
    """With an EGL library that cannot load, connect() raises one RuntimeError that says what to install.

    The failure is real: a file named libEGL.so.1 that is not a shared object comes first on LD_LIBRARY_PATH, so
    the dynamic loader refuses it whichever EGL loader (glvnd or not) the machine has.
    """
    (tmp_path / "libEGL.so.1").write_text("not a shared object\n")
    (tmp_path / "libEGL.so").write_text("not a shared object\n")
    code = (
        "from simreal.real_bridge import MujocoBridge\n"
        "from simreal import tasks\n"
        "b = MujocoBridge(tasks.REACH, gap='none')\n"
        "try:\n"
        "    b.connect()\n"
        "except RuntimeError as e:\n"
        "    print('MSG:' + str(e))\n"
        "else:\n"
        "    print('NOERROR')\n"
    )
    ld_path = ":".join(p for p in (str(tmp_path), os.environ.get("LD_LIBRARY_PATH", "")) if p)
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "LD_LIBRARY_PATH": ld_path}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith(("MSG:", "NOERROR"))), out.stdout + out.stderr)
    assert line.startswith("MSG:"), line
    assert "libegl1" in line and "libgl1-mesa-dri" in line and "\n" not in line


def test_simulated_gl_failure_is_one_clear_runtime_error(monkeypatch):
    """Any GL backend failure inside connect() becomes one RuntimeError with the install hint; nothing stays open.

    Covers failures inside the GL backend after EGL has loaded; the subprocess test above covers EGL failing to load."""
    from simreal.real_bridge import _mj_render

    class FailingContext:
        def __init__(self, width, height):
            raise ImportError("Cannot initialize a EGL device display.\nsecond line")

    monkeypatch.setattr(_mj_render, "_gl_context_class", lambda: FailingContext)
    bridge = MujocoBridge(tasks.REACH, gap="none")
    with pytest.raises(RuntimeError) as info:
        bridge.connect()
    message = str(info.value)
    assert "libegl1" in message and "libgl1-mesa-dri" in message and "Cannot initialize a EGL device display" in message
    assert "\n" not in message and "second line" not in message
    assert not bridge.is_connected


def test_importing_mujoco_first_still_renders_headless():
    """A script that imports mujoco before simreal (so mujoco picks GLFW) still renders through EGL."""
    code = (
        "import mujoco\n"
        "from simreal.real_bridge import MujocoBridge\n"
        "from simreal import tasks\n"
        "with MujocoBridge(tasks.REACH, gap='none') as b:\n"
        "    print('STD', float(b.get_observation()['image'].std()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    std = float(next(ln for ln in out.stdout.splitlines() if ln.startswith("STD")).split()[1])
    assert std > 10


def test_egl_error_message_format():
    msg = egl_error_message(ImportError("Cannot initialize a EGL device display.\nmore detail"))
    assert "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri" in msg
    assert "Cannot initialize a EGL device display." in msg and "more detail" not in msg
    assert "\n" not in msg
