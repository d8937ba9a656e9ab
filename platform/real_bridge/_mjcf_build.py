"""Build reality's MuJoCo model with ``mujoco.MjSpec``: the pybullet_data Panda URDF plus the scene.

The robot comes from the *same* URDF that PyBullet and Pinocchio load. MuJoCo
compiles URDF directly; before that, the URDF text is rewritten so that

- ``package://`` mesh URIs become paths relative to a ``meshdir`` compiler
  option pointing at the URDF's folder (nothing is copied or downloaded);
- the ``<visual>`` elements are dropped and the collision meshes are drawn
  instead. MuJoCo's OBJ decoder keeps only part of the multi-object visual
  meshes (e.g. 42 of the hand's 7078 faces), and their ~100k triangles would
  cost ~3 ms of the 3.3 ms control-step budget per 64×64 frame on llvmpipe;
  the convex collision meshes (~3.7k triangles) render whole in ~0.5 ms and
  look the same at 64×64;
- ``fusestatic`` is off, so ``panda_link8``, ``panda_hand`` and
  ``panda_grasptarget`` stay separate bodies whose poses can be compared with
  Pinocchio's frames.

Then, in code: gravity compensation, joint damping and armature, actuators, the
table, the cube, the push goal marker, lights and the fixed camera, and the
``GapSample`` on top of all of them.

**Actuators.** Each arm joint has two actuators that together form a PD law
with velocity feedforward around a ramped target:

    tau = kp (q_ref - q) + kv (dq_ref - dq),     q_ref(t) = q_0 + dq_ref t

- an integrated-velocity actuator (MJCF ``intvelocity``: activation ``q_ref``
  integrates its control ``dq_ref``, force ``kp (q_ref - q)``), and
- a velocity actuator (force ``kv (dq_ref - dq)``) fed the same ``dq_ref``.

Over one control period the bridge sets ``q_ref = q`` and ``dq_ref = (q_target
- q) / ctrl_dt``, so MuJoCo itself interpolates the joint target linearly from
``q`` to ``q_target`` across the substeps: one ``mj_step(nstep=N)`` call per
control step. The same mechanism is reality's velocity interface in real-time
mode: the last ``dq_ref`` keeps being executed until the next command. Gravity
is compensated on the links, as the Franka's own controller does, with the
*nominal* masses (``gravcomp = 1 / mass_factor``), so a mass gap shows as a
gravity-induced tracking error.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import mujoco  # imported after simreal.real_bridge's __init__ has set MUJOCO_GL (see mujoco_backend)
import numpy as np

from simreal import scene
from simreal.real_bridge.gap import MASS_LINK_NAMES, GapSample
from simreal.tasks import TaskSpec

# --- nominal dynamics (the gap multiplies these) ------------------------------------

NOMINAL_JOINT_DAMPING_NMS = 1.0
"""Viscous joint damping of every arm joint, N·m·s/rad (as in MuJoCo Menagerie's Panda)."""
NOMINAL_ARMATURE_KGM2 = 0.1
"""Reflected rotor inertia of every arm joint, kg·m²."""
ARM_KP_NM_RAD = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
"""Position gains of the arm joints, N·m/rad (Menagerie's Panda)."""
ARM_KV_NMS_RAD = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
"""Velocity gains of the arm joints, N·m·s/rad."""
FINGER_KP_N_M = 200.0
FINGER_KV_NS_M = 10.0

# The only light: directional, from above and slightly from the camera side, carrying the ambient term too.
KEY_LIGHT_DIR = (-0.3, 0.2, -1.0)
KEY_LIGHT_DIFFUSE = 0.7
KEY_LIGHT_SPECULAR = 0.2
AMBIENT = 0.35
BACKGROUND_WALL_DISTANCE_M = 1.2
"""A flat wall of ``scene.COLOR_BACKGROUND`` this far behind the robot fills the view above the table."""

CAMERA_NAME = "front"
CUBE_BODY = "cube"
GOAL_BODY = "goal_marker"
TABLE_GEOM = "table"


@dataclasses.dataclass(frozen=True)
class RealityLayout:
    """Indices into the compiled model that the bridge reads and writes every step."""

    arm_qpos_adr: np.ndarray  # (7,) int
    arm_dof_adr: np.ndarray  # (7,) int
    finger_qpos_adr: np.ndarray  # (2,) int
    arm_ref_act: np.ndarray  # (7,) actuator ids of the integrated-velocity (q_ref) actuators
    arm_ref_act_adr: np.ndarray  # (7,) their activation addresses in data.act
    arm_vel_act: np.ndarray  # (7,) actuator ids of the velocity (dq_ref) actuators
    finger_act: np.ndarray  # (2,) actuator ids of the finger position actuators
    ee_body: int
    cube_qpos_adr: int | None  # free joint qpos address (x, y, z, qw, qx, qy, qz), None without a cube
    cube_dof_adr: int | None
    cube_body: int | None
    goal_mocap: int | None  # mocap index of the goal marker, None where the task draws no goal
    camera_id: int


def _urdf_for_mujoco(urdf_path: str) -> str:
    """The Panda URDF as MuJoCo-compilable text: collision meshes only, relative mesh paths, compiler options."""
    tree = ET.parse(urdf_path)
    root = tree.getroot()
    for link in root.iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn.startswith("package://"):
            mesh.set("filename", fn[len("package://") :])
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(
        mj,
        "compiler",
        {
            "meshdir": scene.panda_package_dir(),
            "strippath": "false",
            "discardvisual": "false",
            "fusestatic": "false",
            "balanceinertia": "true",
        },
    )
    return ET.tostring(root, encoding="unicode")


def camera_pose_mujoco(camera: scene.CameraSpec, sample: GapSample) -> tuple[np.ndarray, np.ndarray, float]:
    """``(pos_m, quat_wxyz, fovy_deg)`` of the MuJoCo camera for ``camera`` with the sample's offsets.

    ``CameraSpec.oRcam`` is the OpenCV camera frame (x right, y down, z
    forward); the calibration error rotates it about its own axes. MuJoCo
    cameras look along their -z axis with +y up, so the MuJoCo frame is the
    OpenCV one with y and z flipped: ``oRmj = oRcv · diag(1, -1, -1)``.
    """
    oRcv = camera.oRcam() @ _rotvec_to_matrix(np.deg2rad(sample.camera_rot_offset_deg))
    oRmj = oRcv @ np.diag([1.0, -1.0, -1.0])
    quat_wxyz = np.zeros(4)
    mujoco.mju_mat2Quat(quat_wxyz, np.ascontiguousarray(oRmj).reshape(9))
    pos_m = np.asarray(camera.eye_pos_m, float) + sample.camera_pos_offset_m
    return pos_m, quat_wxyz, float(camera.fovy_deg + sample.camera_fovy_offset_deg)


def _rotvec_to_matrix(rotvec_rad: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: R = I + sin(t) K + (1 - cos(t)) K², with K the skew matrix of the unit axis."""
    theta = float(np.linalg.norm(rotvec_rad))
    if theta == 0.0:
        return np.eye(3)
    k = np.asarray(rotvec_rad) / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * K @ K


def _key_light_dir(sample: GapSample) -> np.ndarray:
    """The key light direction tilted by the sample's offsets (degrees about world x, then world y)."""
    d = np.asarray(KEY_LIGHT_DIR, float)
    d /= np.linalg.norm(d)
    ax, ay = np.deg2rad(sample.light_dir_offset_deg)
    d = _rotvec_to_matrix(np.array([0.0, ay, 0.0])) @ _rotvec_to_matrix(np.array([ax, 0.0, 0.0])) @ d
    return d


def build_reality_model(
    task: TaskSpec, camera: scene.CameraSpec, sample: GapSample, timestep_s: float
) -> tuple[mujoco.MjModel, RealityLayout]:
    """Compile reality for ``task`` with the gap ``sample`` applied; see the module docstring."""
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(scene.panda_urdf_path()))
    spec.modelname = f"simreal_reality_{task.name}"

    # -- options and rendering settings --------------------------------------------------
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # A 64x64 offscreen buffer with no multisampling and no shadow map: the defaults
    # (640x480, 4x MSAA, 4096² shadow map) cost ~75 ms per frame on llvmpipe.
    spec.visual.global_.offwidth = camera.width_px
    spec.visual.global_.offheight = camera.height_px
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    # Coarse tessellation of the primitive geoms (box faces, the goal disc): ~0.1 ms less per frame,
    # no visible change at 64x64.
    spec.visual.quality.numquads = 1
    spec.visual.quality.numstacks = 2
    spec.visual.quality.numslices = 16
    spec.stat.extent = 1.0  # so that znear / zfar below are in metres
    spec.visual.map.znear = camera.near_m
    spec.visual.map.zfar = camera.far_m
    spec.visual.headlight.active = 0  # one light only: each extra light costs ~0.25 ms per frame on llvmpipe

    # -- robot: gravity compensation, joints, colours, contacts ---------------------------
    for name, factor in zip(MASS_LINK_NAMES, sample.link_mass_factor):
        body = spec.body(name)
        body.mass = body.mass * factor
        body.inertia = np.asarray(body.inertia) * factor
        body.gravcomp = 1.0 / factor  # compensates the nominal weight only
    robot_rgba = [*sample.robot_rgb, 1.0]
    for geom in spec.geoms:  # only robot geoms exist so far
        geom.rgba = robot_rgba
        geom.contype = 1
        geom.conaffinity = 0  # no self-collision (PyBullet's default too); collides with table and cube
        geom.group = 0
    for i, jname in enumerate(scene.ARM_JOINT_NAMES):
        j = spec.joint(jname)
        damping = np.zeros_like(np.asarray(j.damping, float))
        damping[0] = NOMINAL_JOINT_DAMPING_NMS * sample.joint_damping_factor[i]
        j.damping = damping
        j.armature = NOMINAL_ARMATURE_KGM2 * sample.armature_factor[i]
        j.frictionloss = float(sample.joint_frictionloss_nm[i])

    # -- actuators ---------------------------------------------------------------------
    efforts = _urdf_efforts(scene.panda_urdf_path())
    for i, jname in enumerate(scene.ARM_JOINT_NAMES):
        kp = ARM_KP_NM_RAD[i] * sample.actuator_kp_factor[i]
        kv = ARM_KV_NMS_RAD[i] * sample.actuator_kv_factor[i]
        lo, hi = spec.joint(jname).range
        ref = spec.add_actuator(name=f"{jname}_ref", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        ref.set_to_intvelocity(kp=kp, kv=0.0)
        ref.actlimited = mujoco.mjtLimited.mjLIMITED_TRUE
        ref.actrange = [lo, hi]
        ref.actearly = False
        ref.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        ref.forcerange = [-efforts[jname], efforts[jname]]
        vel = spec.add_actuator(name=f"{jname}_vel", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        vel.set_to_velocity(kv=kv)
        vel.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        vel.forcerange = [-efforts[jname], efforts[jname]]
    for jname in scene.FINGER_JOINT_NAMES:
        fa = spec.add_actuator(name=f"{jname}_pos", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        fa.set_to_position(kp=FINGER_KP_N_M, kv=FINGER_KV_NS_M)
        fa.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        fa.forcerange = [-efforts[jname], efforts[jname]]

    wb = spec.worldbody
    # -- table -------------------------------------------------------------------------
    hx, hy, hz = scene.TABLE_HALF_EXTENTS_M
    table = wb.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        pos=[scene.TABLE_CENTER_XY_M[0], scene.TABLE_CENTER_XY_M[1], scene.TABLE_TOP_Z_M - hz],
        rgba=[*sample.table_rgb, 1.0],
        contype=1,
        conaffinity=1,
    )
    if sample.table_texture_strength > 0:
        k = sample.table_texture_strength
        tex = spec.add_texture(
            name="table_checker",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            width=64,
            height=64,
            rgb1=np.clip(sample.table_rgb * (1.0 + k), 0.0, 1.0),
            rgb2=np.clip(sample.table_rgb * (1.0 - k), 0.0, 1.0),
            colorspace=mujoco.mjtColorSpace.mjCOLORSPACE_LINEAR,  # as geom rgba; 'auto' would decode it as sRGB
        )
        mat = spec.add_material(name="table_mat", texrepeat=[8.0, 8.0], texuniform=True, rgba=[1.0, 1.0, 1.0, 1.0])
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        table.material = mat.name
        table.rgba = [1.0, 1.0, 1.0, 1.0]  # a geom's own rgba multiplies its texture: the texture carries the colour
    # A background wall behind the robot, so the view above the table is scene.COLOR_BACKGROUND, not black.
    # Its face toward the camera (normal +x) gets ambient plus a little of the key light; emission makes up
    # the rest, so that under the nominal light it shows exactly its nominal colour.
    key_dir = np.asarray(KEY_LIGHT_DIR, float) / np.linalg.norm(KEY_LIGHT_DIR)
    lit = AMBIENT + KEY_LIGHT_DIFFUSE * max(0.0, -key_dir[0])
    wall_mat = spec.add_material(
        name="background_mat", emission=max(0.0, 1.0 - lit), specular=0.0, rgba=[*scene.COLOR_BACKGROUND, 1.0]
    )
    wb.add_geom(
        name="background",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.01, 4.0, 3.0],
        pos=[-BACKGROUND_WALL_DISTANCE_M, 0.0, 0.0],
        material=wall_mat.name,
        contype=0,
        conaffinity=0,
    )

    # -- cube --------------------------------------------------------------------------
    # position and push use the cube; reach parks it out of view (scene.CUBE_PARKED_POS_M)
    s = scene.CUBE_HALF_SIZE_M
    cube = wb.add_body(name=CUBE_BODY, pos=[0.5, 0.0, scene.TABLE_TOP_Z_M + s])
    cube.add_freejoint(name="cube_free")
    cube.add_geom(
        name="cube",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[s, s, s],
        mass=scene.CUBE_MASS_KG * sample.cube_mass_factor,
        friction=[scene.CUBE_FRICTION * sample.cube_friction_factor, 0.005, 0.0001],
        rgba=[*sample.cube_rgb, 1.0],
        contype=1,
        conaffinity=1,
    )

    # -- push goal marker (visual only) -----------------------------------------------------
    if task.name == "push":
        goal = wb.add_body(name=GOAL_BODY, mocap=True, pos=[*task.goal_pos_m[:2], scene.TABLE_TOP_Z_M])
        goal.add_geom(
            name="goal_marker",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[scene.GOAL_MARKER_RADIUS_M, scene.GOAL_MARKER_HEIGHT_M / 2.0, 0.0],
            pos=[0.0, 0.0, scene.GOAL_MARKER_HEIGHT_M / 2.0],
            rgba=[*scene.COLOR_GOAL, 1.0],
            contype=0,
            conaffinity=0,
        )

    # -- light and camera ------------------------------------------------------------
    wb.add_light(
        name="key",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0.5, 0.0, 2.0],
        dir=_key_light_dir(sample),
        diffuse=[KEY_LIGHT_DIFFUSE * sample.light_intensity_factor] * 3,
        specular=[KEY_LIGHT_SPECULAR * sample.light_intensity_factor] * 3,
        ambient=[AMBIENT] * 3,
        castshadow=False,  # a shadow map costs tens of ms per frame on llvmpipe
    )
    cam_pos, cam_quat_wxyz, fovy_deg = camera_pose_mujoco(camera, sample)
    wb.add_camera(name=CAMERA_NAME, pos=cam_pos, quat=cam_quat_wxyz, fovy=fovy_deg)

    model = spec.compile()
    return model, _layout(model, task)


def _urdf_efforts(urdf_path: str) -> dict[str, float]:
    """Joint effort limits (N·m or N) from the URDF ``<limit effort=...>`` tags."""
    out = {}
    for joint in ET.parse(urdf_path).getroot().iter("joint"):
        limit = joint.find("limit")
        if limit is not None and "effort" in limit.attrib:
            out[joint.get("name")] = float(limit.get("effort"))
    return out


def _layout(model: mujoco.MjModel, task: TaskSpec) -> RealityLayout:
    def jid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    def aid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

    arm_j = [jid(n) for n in scene.ARM_JOINT_NAMES]
    ref = np.array([aid(f"{n}_ref") for n in scene.ARM_JOINT_NAMES])
    cube_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, CUBE_BODY)
    goal_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, GOAL_BODY)
    cube_j = jid("cube_free")
    return RealityLayout(
        arm_qpos_adr=np.array([model.jnt_qposadr[j] for j in arm_j]),
        arm_dof_adr=np.array([model.jnt_dofadr[j] for j in arm_j]),
        finger_qpos_adr=np.array([model.jnt_qposadr[jid(n)] for n in scene.FINGER_JOINT_NAMES]),
        arm_ref_act=ref,
        arm_ref_act_adr=np.array([model.actuator_actadr[a] for a in ref]),
        arm_vel_act=np.array([aid(f"{n}_vel") for n in scene.ARM_JOINT_NAMES]),
        finger_act=np.array([aid(f"{n}_pos") for n in scene.FINGER_JOINT_NAMES]),
        ee_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, scene.EE_FRAME),
        cube_qpos_adr=int(model.jnt_qposadr[cube_j]) if cube_j >= 0 else None,
        cube_dof_adr=int(model.jnt_dofadr[cube_j]) if cube_j >= 0 else None,
        cube_body=cube_body if cube_body >= 0 else None,
        goal_mocap=int(model.body_mocapid[goal_body]) if goal_body >= 0 else None,
        camera_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME),
    )
