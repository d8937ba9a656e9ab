"""The 3-D scene of one client: the Panda posed from the recorded joints, its sim ghost, cube, goal, bounds, EE trail.

Every node is added to the client's own scene (``client.scene``), not the
server's shared one, so each browser tab shows the frame *it* is on.

The Panda comes from pybullet_data's ``franka_panda/panda.urdf``, loaded once
per process with yourdfpy (:class:`RobotModels`) and drawn per client with
:class:`viser.extras.ViserUrdf`. The solid arm uses the URDF's textured
visual meshes; the translucent ghost of a pair's sim arm uses its much
lighter collision meshes, which have the same silhouette.
"""

from __future__ import annotations

import functools
import io
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import viser
import yourdfpy
from viser.extras import ViserUrdf

from simreal import scene as S
from simreal.kinematics import workspace_bounds

from simreal.dashboard._episode import EpisodeView, Track

ROBOT_ROOT = "/robot"
GHOST_ROOT = "/ghost"
GHOST_RGBA = (0.25, 0.55, 1.0, 0.35)
"""Colour and opacity of the sim ghost arm (and its cube)."""
AREA_RGB = (40, 110, 230)
SAFETY_RGB = (240, 140, 20)
TRAIL_RGB = (220, 30, 120)
GHOST_TRAIL_RGB = (60, 140, 255)
GOAL_RADIUS_M = 0.012
HEMISPHERE_INTENSITY = 1.6
MESH_ROUGHNESS = 0.6
"""Roughness of the arm's (matte) materials."""
LINE_PX = 2.0
"""Thickness of the bounds and trail lines, in screen pixels."""


def _rgb255(rgb01: tuple[float, ...]) -> tuple[int, int, int]:
    return tuple(int(round(255 * c)) for c in rgb01[:3])  # type: ignore[return-value]


def resolve_mesh_uri(fname: str, *, urdf_dir: Path) -> str:
    """yourdfpy filename handler: ``package://meshes/x.obj`` and relative paths resolve against the URDF's directory.

    pybullet_data's Panda URDF names its meshes ``package://meshes/...``
    relative to the URDF itself (there is no ROS package to look up).
    """
    prefix = "package://"
    rel = fname[len(prefix) :] if fname.startswith(prefix) else fname
    path = Path(rel)
    return str(path if path.is_absolute() else urdf_dir / path)


def box_edges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 12 edges ``(12, 2, 3)`` of the axis-aligned box ``[lo, hi]``, as line segments."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    # Corners are indexed by bits (x, y, z); an edge joins two corners that differ in one bit.
    edges = [(i, i | bit) for i in range(8) for bit in (4, 2, 1) if not i & bit]
    return np.stack([corners[[a, b]] for a, b in edges])


def trail_segments(points: np.ndarray) -> np.ndarray:
    """Consecutive points ``(n, 3)`` as ``n - 1`` segments ``(n - 1, 2, 3)``."""
    return np.stack([points[:-1], points[1:]], axis=1)


class RobotModels:
    """The Panda URDF, loaded once per process and shared read-only by every client's scene.

    ``yourdfpy.URDF.update_cfg`` mutates the model it is called on, and
    ViserUrdf calls it on the model it was given, so each model has a lock
    that is held while a client poses its arm. The GLB encoding of the
    textured meshes (about 1.5 s of CPU) is done once and cached here.
    """

    def __init__(self, urdf_path: str | Path | None = None) -> None:
        path = Path(urdf_path or S.panda_urdf_path())
        handler = functools.partial(resolve_mesh_uri, urdf_dir=path.parent)
        self.urdf_path = path
        with warnings.catch_warnings():
            # yourdfpy calls trimesh's deprecated Scene.dump(concatenate=True); not ours to fix.
            warnings.filterwarnings("ignore", message=r".*Scene\.dump", category=DeprecationWarning)
            self.visual = yourdfpy.URDF.load(
                path, build_scene_graph=True, load_meshes=True, build_collision_scene_graph=False, load_collision_meshes=False, filename_handler=handler
            )
            """Textured visual meshes: the solid arm."""
            self.collision = yourdfpy.URDF.load(
                path, build_scene_graph=False, load_meshes=False, build_collision_scene_graph=True, load_collision_meshes=True, filename_handler=handler
            )
            """Collision meshes: the ghost arm."""
        self.visual_lock = threading.Lock()
        self.collision_lock = threading.Lock()
        self.glb_cache: dict[str, bytes] = {}
        self.glb_lock = threading.Lock()
        names = list(self.visual.actuated_joint_names)
        missing = [n for n in S.ARM_JOINT_NAMES if n not in names]
        if missing:
            raise ValueError(f"{path}: URDF lacks the arm joints {missing}")
        self._arm_slots = [names.index(n) for n in S.ARM_JOINT_NAMES]
        self.num_actuated = len(names)

    def cfg(self, joint_pos: np.ndarray) -> np.ndarray:
        """The yourdfpy configuration for 7 arm angles; the finger joints are held at ``FINGER_POS_M``."""
        cfg = np.full(self.num_actuated, S.FINGER_POS_M, np.float64)
        cfg[self._arm_slots] = joint_pos
        return cfg

    def glb(self, name: str, mesh: trimesh.Trimesh) -> bytes:
        """The GLB bytes of the mesh ViserUrdf places at scene node ``name`` (encoded once).

        The OBJ materials carry no metalness, which glTF reads as its default,
        fully metallic: lit without an environment map such a surface renders
        nearly black. They are exported as a matte (metallic 0) material with
        the same texture and colour.
        """
        with self.glb_lock:
            data = self.glb_cache.get(name)
            if data is None:
                mesh = mesh.copy()
                material = getattr(mesh.visual, "material", None)
                if material is not None and hasattr(material, "to_pbr"):
                    pbr = material.to_pbr()
                    pbr.metallicFactor = 0.0
                    pbr.roughnessFactor = MESH_ROUGHNESS
                    mesh.visual.material = pbr
                with io.BytesIO() as buf:
                    mesh.export(buf, file_type="glb")
                    data = buf.getvalue()
                self.glb_cache[name] = data
            return data


class _CachingSceneApi:
    """A client's SceneApi as ViserUrdf sees it: GLBs come from the shared cache, frame handles are recorded.

    ViserUrdf only calls ``add_frame``, ``add_mesh_trimesh`` and
    ``add_mesh_simple`` on ``target.scene``; everything else is passed
    through. The mesh a node name holds never changes (it is the link's
    geometry in the link frame), so caching by name is exact.
    """

    def __init__(self, scene: viser.SceneApi, models: RobotModels) -> None:
        self._scene = scene
        self._models = models
        self.frames: dict[str, viser.FrameHandle] = {}

    def add_frame(self, name: str, *args: Any, **kwargs: Any) -> viser.FrameHandle:
        handle = self._scene.add_frame(name, *args, **kwargs)
        self.frames[name] = handle
        return handle

    def add_mesh_trimesh(self, name: str, mesh: trimesh.Trimesh, **kwargs: Any) -> viser.GlbHandle:
        return self._scene.add_glb(name, glb_data=self._models.glb(name, mesh), **kwargs)

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._scene, attr)


class _UrdfTarget:
    """Stands in for the ClientHandle that ViserUrdf takes: it reads only ``.scene``."""

    def __init__(self, scene: viser.SceneApi, models: RobotModels) -> None:
        self.scene = _CachingSceneApi(scene, models)


class ClientScene:
    """The 3-D scene of one client. Call :meth:`set_view` when the episode changes, :meth:`show_frame` per frame."""

    def __init__(self, client: viser.ClientHandle, models: RobotModels, *, shadows: bool = False) -> None:
        """Build the static scene; ``shadows`` turns on the default lights' shadows (a 4x triangle load)."""
        self._models = models
        s = client.scene
        self._s = s
        s.set_up_direction("+z")
        s.configure_default_lights(enabled=True, cast_shadow=shadows)
        # viser's default image-based lighting prefilters an HDRI on the GPU when a tab opens:
        # about 8 s of CPU per tab in software WebGL (no GPU), before the page answers input.
        # A hemisphere light gives a similar soft fill for free.
        s.configure_environment_map(None)
        s.add_light_hemisphere(
            "/lights/fill", sky_color=(255, 255, 255), ground_color=(140, 130, 120), intensity=HEMISPHERE_INTENSITY, position=(0.0, 0.0, 1.0)
        )
        hx, hy, hz = S.TABLE_HALF_EXTENTS_M
        s.add_box(
            "/table",
            color=_rgb255(S.COLOR_TABLE),
            dimensions=(2 * hx, 2 * hy, 2 * hz),
            position=(*S.TABLE_CENTER_XY_M, S.TABLE_TOP_Z_M - hz),
            cast_shadow=False,
        )
        s.add_frame(ROBOT_ROOT, show_axes=False)
        self._robot_target = _UrdfTarget(s, models)
        with models.visual_lock:
            self.robot = ViserUrdf(self._robot_target, models.visual, root_node_name=ROBOT_ROOT)
        self._ghost_root = s.add_frame(GHOST_ROOT, show_axes=False, visible=False)
        self._ghost_target = _UrdfTarget(s, models)
        with models.collision_lock:
            self.ghost = ViserUrdf(
                self._ghost_target,
                models.collision,
                root_node_name=GHOST_ROOT,
                load_meshes=False,
                load_collision_meshes=True,
                collision_mesh_color_override=GHOST_RGBA,
            )
        cube_dims = (2 * S.CUBE_HALF_SIZE_M,) * 3
        self._cube = s.add_box("/cube", color=_rgb255(S.COLOR_CUBE), dimensions=cube_dims, visible=False)
        self._ghost_cube = s.add_box("/ghost_cube", color=_rgb255(GHOST_RGBA), dimensions=cube_dims, opacity=GHOST_RGBA[3], visible=False)
        self._goal = s.add_icosphere("/goal", radius=GOAL_RADIUS_M, color=_rgb255(S.COLOR_GOAL), visible=False)
        self._bounds: list[viser.SceneNodeHandle] = []
        self._trails: dict[str, viser.SceneNodeHandle] = {}
        self.robot_cfg: np.ndarray | None = None
        """The configuration last applied to the solid arm (yourdfpy actuated-joint order)."""
        self.ghost_cfg: np.ndarray | None = None
        """The configuration last applied to the ghost arm, None when no ghost is shown."""

    # ------------------------------------------------------------------ episode

    def set_view(self, view: EpisodeView | None) -> None:
        """Draw the episode's workspace bounds and show the ghost only for pairs."""
        for handle in self._bounds:
            handle.remove()
        self._bounds = []
        for handle in self._trails.values():
            handle.visible = False
        self._ghost_root.visible = view is not None and view.paired
        self._ghost_cube.visible = False
        if view is None:
            self._cube.visible = self._goal.visible = False
            return
        if view.task is not None:
            b = workspace_bounds(view.task)
            for name, lo, hi, rgb in (("area", b.area_lo_m, b.area_hi_m, AREA_RGB), ("safety", b.safety_lo_m, b.safety_hi_m, SAFETY_RGB)):
                edges = box_edges(lo, hi)
                self._bounds.append(self._s.add_line_segments(f"/workspace/{name}", edges, rgb, thickness=LINE_PX, thickness_units="screen"))
        if not view.paired:
            self.ghost_cfg = None

    # ------------------------------------------------------------------ frame

    def show_frame(self, view: EpisodeView, t: int) -> None:
        """Pose the arm(s) and move cube, goal and trail to timeline frame ``t``."""
        cfg = self._models.cfg(view.main.joint_pos(t))
        with self._models.visual_lock:
            self.robot.update_cfg(cfg)
        self.robot_cfg = cfg
        if view.ghost is not None:
            gcfg = self._models.cfg(view.ghost.joint_pos(t))
            with self._models.collision_lock:
                self.ghost.update_cfg(gcfg)
            self.ghost_cfg = gcfg
        self._place(self._cube, view.main.cube_pos(t))
        self._place(self._ghost_cube, view.ghost.cube_pos(t) if view.ghost is not None else None)
        goal = view.main.goal_pos(t)
        self._place(self._goal, goal)
        self._draw_trail("main", view.main, t, TRAIL_RGB)
        if view.ghost is not None:
            self._draw_trail("ghost", view.ghost, t, GHOST_TRAIL_RGB)

    @staticmethod
    def _place(handle: viser.SceneNodeHandle, pos: np.ndarray | None) -> None:
        if pos is None:
            handle.visible = False
        else:
            handle.position = tuple(pos)
            handle.visible = True

    def _draw_trail(self, key: str, track: Track, t: int, rgb: tuple[int, int, int]) -> None:
        """The EE path from frame 0 to ``t`` (re-added each frame: viser replaces a node added under the same name)."""
        pts = track.ee_trail(t)
        if len(pts) < 2:
            if key in self._trails:
                self._trails[key].visible = False
            return
        self._trails[key] = self._s.add_line_segments(f"/trail/{key}", trail_segments(pts), rgb, thickness=LINE_PX, thickness_units="screen")

    # ------------------------------------------------------------------ introspection

    def robot_node_poses(self) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
        """``{node name: (wxyz, position)}`` of the solid arm's joint frames as last sent to the client."""
        return {name: (tuple(map(float, h.wxyz)), tuple(map(float, h.position))) for name, h in self._robot_target.scene.frames.items()}
