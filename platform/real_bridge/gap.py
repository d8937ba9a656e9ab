"""``GapSpec``: the sim-to-real gap between PyBullet (sim) and MuJoCo (reality), knob by knob.

Reality is **one fixed world**. A ``GapSpec`` says how far that world may
deviate from the nominal scene of ``simreal.scene``; ``GapSpec.sample(rng)``
draws one concrete world (a ``GapSample``) from it, and the MuJoCo bridge draws
its sample once, at construction, from ``gap_seed``. Only the per-frame sensor
noise and the per-step action noise are redrawn, from a noise rng the env
reseeds before each episode (``MujocoBridge.set_noise_seed``).

Every knob is documented by its distribution and operation, with ``u ~ U(-1, 1)``
an independent unit variate per element, e.g. ``# Joint damping: ×(1 + a·u)``.

**Scale.** ``scale`` multiplies every deviation from nominal:
``effective = nominal + scale · (knob - nominal)``. ``scale = 0`` is the
``none`` world exactly; ``scale = 2`` doubles every spread. Integer knobs
(latency, JPEG quality) are rounded half-up after scaling.

**Draws are scale-stable.** ``sample`` always draws the same unit variates in
the same order, whatever the knob values. A world at ``scale = 0.5`` is thus
the world at ``scale = 1`` moved halfway back to nominal, so a scale sweep
varies the *size* of the gap and not its direction.

The engines differ even at ``none`` (contacts, integrators, renderers): that
floor is real, and is measured rather than hidden.
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
from typing import Any

import numpy as np

from simreal import scene
from simreal.tasks import ACTION_SCALE_M_S

N_ARM_JOINTS = 7

MASS_LINK_NAMES = tuple(f"panda_link{i}" for i in range(1, 8)) + ("panda_hand", "panda_leftfinger", "panda_rightfinger")
"""The moving robot links whose masses (and inertias) the gap perturbs."""

SURFACE_MAX_SATURATION = 0.3
"""The jittered table and robot colours are desaturated to at most this HSV saturation, well under the
push reward's cube threshold (120/255 = 0.47), so that no table or robot pixel is ever segmented as the cube."""

CUBE_HUE_LIMIT_DEG = 10.0
"""The cube's hue stays within this many degrees of red so that the push reward's
HSV segmentation (``simreal.tasks.cube_centroid_px``, hue within 24° of red) keeps working."""

JPEG_OFF = 100
"""``jpeg_quality`` at this value means no JPEG compression at all (the nominal camera)."""


@dataclasses.dataclass(frozen=True)
class GapSpec:
    """The size of the sim-to-real gap, one field per knob (defaults are the nominal, gap-free world).

    Relative knobs (``*_rel``) must stay below 1 after scaling so that every
    multiplied quantity stays positive.
    """

    name: str = "custom"
    """Label recorded in datasets and reports (presets set it; derived specs append '/dynamics' or '/visual')."""
    scale: float = 1.0
    """Multiplies every deviation from nominal; 0 gives the gap-free world exactly."""

    # --- dynamics -----------------------------------------------------------------
    joint_damping_rel: float = 0.0
    """Joint damping: ×(1 + a·u) per arm joint, nominal ``_mjcf_build.NOMINAL_JOINT_DAMPING_NMS``
    (1 N·m·s/rad)."""
    joint_frictionloss_max_nm: float = 0.0
    """Joint friction loss (dry friction): a·(1 + u)/2, i.e. U(0, a) N·m per arm joint, nominal 0."""
    armature_rel: float = 0.0
    """Rotor armature (reflected inertia): ×(1 + a·u) per arm joint,
    nominal ``_mjcf_build.NOMINAL_ARMATURE_KGM2`` (0.1 kg·m²)."""
    actuator_kp_rel: float = 0.0
    """Position gain of each arm actuator: ×(1 + a·u)."""
    actuator_kv_rel: float = 0.0
    """Velocity gain of each arm actuator: ×(1 + a·u)."""
    link_mass_rel: float = 0.0
    """Mass and rotational inertia of each link in ``MASS_LINK_NAMES``: ×(1 + a·u). The arm's gravity
    compensation keeps using the nominal masses, so a mass error shows as a gravity-induced tracking error."""
    cube_mass_rel: float = 0.0
    """Cube mass: ×(1 + a·u), nominal ``scene.CUBE_MASS_KG``."""
    cube_friction_rel: float = 0.0
    """Cube sliding friction coefficient: ×(1 + a·u), nominal ``scene.CUBE_FRICTION``."""
    latency_steps: int = 0
    """Control latency: each joint-target command is executed this many control steps late (fixed, no draw).
    The delayed command is the target's increment over the joints it was computed from, applied from where
    the arm is when it arrives, so latency shifts motion in time without changing its speed."""
    action_noise_frac: float = 0.0
    """Action noise: each commanded EE velocity component + N(0, (a·ACTION_SCALE_M_S)²), redrawn every step."""

    # --- visual -------------------------------------------------------------------
    camera_pos_offset_max_m: float = 0.0
    """Camera position: + a·u m per world axis (the calibration error of the eye point)."""
    camera_rot_offset_max_deg: float = 0.0
    """Camera orientation: rotated by the rotation vector a·u degrees (3,), in the camera's own
    right / down / forward axes."""
    camera_fovy_offset_max_deg: float = 0.0
    """Camera vertical field of view: + a·u degrees."""
    light_dir_offset_max_deg: float = 0.0
    """Key light direction: tilted by a·u degrees about the world x and y axes."""
    light_intensity_rel: float = 0.0
    """Key light diffuse and specular intensity: ×(1 + a·u)."""
    table_rgb_jitter: float = 0.0
    """Table colour: + a·u per RGB channel (in [0, 1] units), clipped to [0, 1], then desaturated
    to at most ``SURFACE_MAX_SATURATION`` (hue and value kept) so it never looks like the cube."""
    robot_rgb_jitter: float = 0.0
    """Robot colour: + a·u per RGB channel, clipped and desaturated as the table's; one draw for every link."""
    cube_hue_jitter_deg: float = 0.0
    """Cube hue: rotated by a·u degrees; a·scale may not exceed ``CUBE_HUE_LIMIT_DEG`` (segmentation)."""
    cube_sv_rel: float = 0.0
    """Cube HSV saturation and value: each ×(1 + a·u), clipped to [0, 1]."""
    table_texture_strength: float = 0.0
    """Table texture: a checker pattern of colours ×(1 ± a) around the table colour (fixed, no draw); 0 = plain."""
    pixel_noise_std: float = 0.0
    """Sensor noise: + N(0, a²) per pixel and channel in uint8 units, redrawn every frame."""
    blur_sigma_px: float = 0.0
    """Optical blur: Gaussian filter of standard deviation a pixels (fixed, no draw); 0 = off."""
    jpeg_quality: int = JPEG_OFF
    """JPEG artefacts: encode and decode each frame at this quality (fixed); 100 = no JPEG.
    Scaling acts on the deviation from 100: quality = 100 - scale·(100 - q)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"GapSpec.name must be a str, got {self.name!r}")
        if not (isinstance(self.scale, (int, float)) and math.isfinite(self.scale)) or self.scale < 0:
            raise ValueError(f"GapSpec.scale must be a finite number >= 0, got {self.scale!r}")
        for f in dataclasses.fields(self):
            if f.name in ("name", "scale"):
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"GapSpec.{f.name} must be a finite number, got {v!r}")
            if v < 0:
                raise ValueError(f"GapSpec.{f.name} must be >= 0, got {v!r}")
        if not isinstance(self.latency_steps, int):
            raise ValueError(f"GapSpec.latency_steps must be an int, got {self.latency_steps!r}")
        if not isinstance(self.jpeg_quality, int) or not 1 <= self.jpeg_quality <= JPEG_OFF:
            raise ValueError(f"GapSpec.jpeg_quality must be an int in [1, 100] (100 = off), got {self.jpeg_quality!r}")
        for f in _REL_FIELDS:
            if getattr(self, f) * self.scale >= 1.0:
                raise ValueError(
                    f"GapSpec.{f} × scale must be < 1 (a factor ×(1 + a·u) must stay positive), "
                    f"got {getattr(self, f)} × {self.scale}"
                )
        if self.cube_hue_jitter_deg * self.scale > CUBE_HUE_LIMIT_DEG:
            raise ValueError(
                f"GapSpec.cube_hue_jitter_deg × scale must be <= {CUBE_HUE_LIMIT_DEG} degrees so the cube stays "
                f"segmentable as red, got {self.cube_hue_jitter_deg} × {self.scale}"
            )
        q = JPEG_OFF - self.scale * (JPEG_OFF - self.jpeg_quality)
        if q < 1:
            raise ValueError(
                f"GapSpec.jpeg_quality at scale {self.scale} would be {q:.1f}: "
                "100 - scale·(100 - jpeg_quality) must be >= 1"
            )

    # -- construction -----------------------------------------------------------------

    @classmethod
    def preset(cls, name: str, scale: float = 1.0) -> "GapSpec":
        """The preset called ``name`` (one of ``GAP_PRESETS``), with its deviations multiplied by ``scale``."""
        if name not in GAP_PRESETS:
            raise ValueError(f"unknown gap preset {name!r}: expected one of {list(GAP_PRESETS)}")
        return dataclasses.replace(GAP_PRESETS[name], scale=float(scale))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of every field (``from_dict`` inverts it exactly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GapSpec":
        """Inverse of ``to_dict``; ValueError naming unknown keys."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"GapSpec.from_dict: unknown keys {unknown}, expected a subset of {sorted(known)}")
        return cls(**d)

    def dynamics_only(self) -> "GapSpec":
        """This gap with every visual knob at nominal (reality looks like the nominal scene)."""
        return dataclasses.replace(self, name=f"{self.name}/dynamics", **_NOMINAL_VISUAL)

    def visual_only(self) -> "GapSpec":
        """This gap with every dynamics knob at nominal (reality moves like the nominal robot)."""
        return dataclasses.replace(self, name=f"{self.name}/visual", **_NOMINAL_DYNAMICS)

    # -- effect ----------------------------------------------------------------------

    def effective(self, field: str) -> float:
        """The value of knob ``field`` after scaling (integers rounded half-up for the integer knobs)."""
        if field not in _NOMINAL:
            raise ValueError(f"unknown GapSpec knob {field!r}: expected one of {list(_NOMINAL)}")
        nominal = _NOMINAL[field]
        v = nominal + self.scale * (getattr(self, field) - nominal)
        if field in ("latency_steps", "jpeg_quality"):
            return int(math.floor(v + 0.5))
        return float(v)

    @property
    def is_none(self) -> bool:
        """True when every knob is at nominal after scaling (the gap-free world)."""
        return all(self.effective(f) == _NOMINAL[f] for f in _NOMINAL)

    def sample(self, rng: np.random.Generator) -> "GapSample":
        """Draw one concrete reality from this spec.

        Always consumes the same unit variates in the same order, so the same
        ``rng`` state gives the same world direction for every knob size (see
        the module docstring).
        """
        e = self.effective
        n = N_ARM_JOINTS

        def unit(k: int) -> np.ndarray:
            return rng.uniform(-1.0, 1.0, size=k)

        def factor(field: str, k: int) -> np.ndarray:
            return 1.0 + e(field) * unit(k)

        damping = factor("joint_damping_rel", n)
        friction = e("joint_frictionloss_max_nm") * 0.5 * (1.0 + unit(n))
        armature = factor("armature_rel", n)
        kp = factor("actuator_kp_rel", n)
        kv = factor("actuator_kv_rel", n)
        link_mass = factor("link_mass_rel", len(MASS_LINK_NAMES))
        cube_mass = float(factor("cube_mass_rel", 1)[0])
        cube_friction = float(factor("cube_friction_rel", 1)[0])
        cam_pos = e("camera_pos_offset_max_m") * unit(3)
        cam_rot = e("camera_rot_offset_max_deg") * unit(3)
        cam_fovy = float(e("camera_fovy_offset_max_deg") * unit(1)[0])
        light_dir = e("light_dir_offset_max_deg") * unit(2)
        light_int = float(factor("light_intensity_rel", 1)[0])
        table_rgb = _jitter_surface_rgb(scene.COLOR_TABLE, e("table_rgb_jitter") * unit(3))
        robot_rgb = _jitter_surface_rgb(scene.COLOR_ROBOT, e("robot_rgb_jitter") * unit(3))
        hue_deg = float(e("cube_hue_jitter_deg") * unit(1)[0])
        sv = factor("cube_sv_rel", 2)
        cube_rgb = _perturb_cube_rgb(hue_deg, sv)
        return GapSample(
            joint_damping_factor=damping,
            joint_frictionloss_nm=friction,
            armature_factor=armature,
            actuator_kp_factor=kp,
            actuator_kv_factor=kv,
            link_mass_factor=link_mass,
            cube_mass_factor=cube_mass,
            cube_friction_factor=cube_friction,
            latency_steps=int(e("latency_steps")),
            action_noise_std_m_s=e("action_noise_frac") * ACTION_SCALE_M_S,
            camera_pos_offset_m=cam_pos,
            camera_rot_offset_deg=cam_rot,
            camera_fovy_offset_deg=cam_fovy,
            light_dir_offset_deg=light_dir,
            light_intensity_factor=light_int,
            table_rgb=table_rgb,
            robot_rgb=robot_rgb,
            cube_rgb=cube_rgb,
            cube_hue_offset_deg=hue_deg,
            table_texture_strength=e("table_texture_strength"),
            pixel_noise_std=e("pixel_noise_std"),
            blur_sigma_px=e("blur_sigma_px"),
            jpeg_quality=int(e("jpeg_quality")),
        )


def _jitter_surface_rgb(nominal_rgb: tuple[float, float, float], offset: np.ndarray) -> np.ndarray:
    """``nominal_rgb + offset`` clipped to [0, 1], with its saturation capped at ``SURFACE_MAX_SATURATION``."""
    rgb = np.clip(np.asarray(nominal_rgb, dtype=np.float64) + offset, 0.0, 1.0)
    if not np.any(offset):
        return rgb
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    if s <= SURFACE_MAX_SATURATION:
        return rgb
    return np.asarray(colorsys.hsv_to_rgb(h, SURFACE_MAX_SATURATION, v), dtype=np.float64)


def _perturb_cube_rgb(hue_deg: float, sv_factor: np.ndarray) -> np.ndarray:
    """The nominal cube colour rotated by ``hue_deg`` in hue, saturation and value scaled by ``sv_factor`` (2,)."""
    if hue_deg == 0.0 and np.all(sv_factor == 1.0):
        return np.asarray(scene.COLOR_CUBE, dtype=np.float64)
    h, s, v = colorsys.rgb_to_hsv(*scene.COLOR_CUBE)
    h = (h + hue_deg / 360.0) % 1.0
    s = float(np.clip(s * sv_factor[0], 0.0, 1.0))
    v = float(np.clip(v * sv_factor[1], 0.0, 1.0))
    return np.asarray(colorsys.hsv_to_rgb(h, s, v), dtype=np.float64)


@dataclasses.dataclass(frozen=True)
class GapSample:
    """One concrete reality drawn from a ``GapSpec``: every factor as a number.

    Factors (``*_factor``) multiply the nominal value; offsets add to it;
    colours are absolute RGB in [0, 1]. Arrays are per arm joint (7,), per link
    in ``MASS_LINK_NAMES`` (10,), or per axis (3,).
    """

    joint_damping_factor: np.ndarray  # (7,)
    joint_frictionloss_nm: np.ndarray  # (7,)
    armature_factor: np.ndarray  # (7,)
    actuator_kp_factor: np.ndarray  # (7,)
    actuator_kv_factor: np.ndarray  # (7,)
    link_mass_factor: np.ndarray  # (10,), order of MASS_LINK_NAMES
    cube_mass_factor: float
    cube_friction_factor: float
    latency_steps: int
    action_noise_std_m_s: float
    camera_pos_offset_m: np.ndarray  # (3,) world frame
    camera_rot_offset_deg: np.ndarray  # (3,) about the camera's right, down, forward axes
    camera_fovy_offset_deg: float
    light_dir_offset_deg: np.ndarray  # (2,) tilt about world x, then world y
    light_intensity_factor: float
    table_rgb: np.ndarray  # (3,)
    robot_rgb: np.ndarray  # (3,)
    cube_rgb: np.ndarray  # (3,)
    cube_hue_offset_deg: float
    table_texture_strength: float
    pixel_noise_std: float
    blur_sigma_px: float
    jpeg_quality: int

    def summary(self) -> dict[str, Any]:
        """JSON-able dict of every factor (arrays as lists), for ``engine_info`` and dataset metadata."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    def equals(self, other: "GapSample") -> bool:
        """Exact equality of every factor (numpy-aware)."""
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self)
        )

    # -- the camera's post-processing -------------------------------------------------

    @property
    def has_image_gap(self) -> bool:
        """True when frames need post-processing (blur, noise or JPEG)."""
        return self.blur_sigma_px > 0 or self.pixel_noise_std > 0 or self.jpeg_quality < JPEG_OFF

    def apply_sensor_gap(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A rendered uint8 RGB frame (H, W, 3) as this reality's camera delivers it.

        In the order light goes through a camera: optical blur (Gaussian,
        sigma ``blur_sigma_px``), then sensor noise (+ N(0, ``pixel_noise_std``²)
        per pixel and channel, rounded and saturated to uint8), then JPEG
        compression at ``jpeg_quality``. Returns ``image`` itself when all three
        are off.

        The noise is drawn by OpenCV's (thread-local) generator, seeded for each
        frame from ``rng``: the same ``rng`` state gives the same noise, at a
        third of the cost of numpy's normal sampler (0.05 vs 0.15 ms a frame).
        """
        if not self.has_image_gap:
            return image
        import cv2

        out = image
        if self.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), sigmaX=self.blur_sigma_px, borderType=cv2.BORDER_REFLECT)
        if self.pixel_noise_std > 0:
            h, w, c = out.shape
            noise = np.empty((h, w * c), dtype=np.float32)  # one channel, so the std applies to every value
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
            cv2.randn(noise, 0.0, float(self.pixel_noise_std))
            out = cv2.add(np.ascontiguousarray(out).reshape(h, w * c), noise, dtype=cv2.CV_8U).reshape(h, w, c)
        if self.jpeg_quality < JPEG_OFF:
            bgr = cv2.cvtColor(out, cv2.COLOR_RGB2BGR)  # the codec's chroma handling assumes BGR order
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise RuntimeError(f"JPEG encoding of a {out.shape} frame at quality {self.jpeg_quality} failed")
            out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        return np.ascontiguousarray(out)


_NOMINAL: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(GapSpec) if f.name not in ("name", "scale")}
DYNAMICS_FIELDS = (
    "joint_damping_rel",
    "joint_frictionloss_max_nm",
    "armature_rel",
    "actuator_kp_rel",
    "actuator_kv_rel",
    "link_mass_rel",
    "cube_mass_rel",
    "cube_friction_rel",
    "latency_steps",
    "action_noise_frac",
)
VISUAL_FIELDS = tuple(f for f in _NOMINAL if f not in DYNAMICS_FIELDS)
_REL_FIELDS = tuple(f for f in _NOMINAL if f.endswith("_rel"))
_NOMINAL_DYNAMICS = {f: _NOMINAL[f] for f in DYNAMICS_FIELDS}
_NOMINAL_VISUAL = {f: _NOMINAL[f] for f in VISUAL_FIELDS}

GAP_PRESETS: dict[str, GapSpec] = {
    "none": GapSpec(name="none"),
    "mild": GapSpec(
        name="mild",
        joint_damping_rel=0.1,
        joint_frictionloss_max_nm=0.05,
        armature_rel=0.1,
        actuator_kp_rel=0.05,
        actuator_kv_rel=0.1,
        link_mass_rel=0.05,
        cube_mass_rel=0.1,
        cube_friction_rel=0.1,
        latency_steps=0,
        action_noise_frac=0.02,
        camera_pos_offset_max_m=0.005,
        camera_rot_offset_max_deg=0.5,
        camera_fovy_offset_max_deg=0.5,
        light_dir_offset_max_deg=5.0,
        light_intensity_rel=0.1,
        table_rgb_jitter=0.03,
        robot_rgb_jitter=0.03,
        cube_hue_jitter_deg=2.0,
        cube_sv_rel=0.05,
        table_texture_strength=0.05,
        pixel_noise_std=2.0,
        blur_sigma_px=0.0,
        jpeg_quality=95,
    ),
    "default": GapSpec(
        name="default",
        joint_damping_rel=0.2,
        joint_frictionloss_max_nm=0.1,
        armature_rel=0.2,
        actuator_kp_rel=0.1,
        actuator_kv_rel=0.2,
        link_mass_rel=0.1,
        cube_mass_rel=0.2,
        cube_friction_rel=0.2,
        latency_steps=1,
        action_noise_frac=0.05,
        camera_pos_offset_max_m=0.01,
        camera_rot_offset_max_deg=1.0,
        camera_fovy_offset_max_deg=1.0,
        light_dir_offset_max_deg=10.0,
        light_intensity_rel=0.2,
        table_rgb_jitter=0.06,
        robot_rgb_jitter=0.06,
        cube_hue_jitter_deg=4.0,
        cube_sv_rel=0.1,
        table_texture_strength=0.1,
        pixel_noise_std=4.0,
        blur_sigma_px=0.5,
        jpeg_quality=85,
    ),
    "hard": GapSpec(
        name="hard",
        joint_damping_rel=0.4,
        joint_frictionloss_max_nm=0.3,
        armature_rel=0.4,
        actuator_kp_rel=0.2,
        actuator_kv_rel=0.4,
        link_mass_rel=0.2,
        cube_mass_rel=0.4,
        cube_friction_rel=0.4,
        latency_steps=2,
        action_noise_frac=0.1,
        camera_pos_offset_max_m=0.02,
        camera_rot_offset_max_deg=2.0,
        camera_fovy_offset_max_deg=2.0,
        light_dir_offset_max_deg=20.0,
        light_intensity_rel=0.35,
        table_rgb_jitter=0.12,
        robot_rgb_jitter=0.12,
        cube_hue_jitter_deg=6.0,
        cube_sv_rel=0.15,
        table_texture_strength=0.25,
        pixel_noise_std=8.0,
        blur_sigma_px=0.8,
        jpeg_quality=60,
    ),
}
"""Named gap sizes, ordered none < mild < default < hard in every knob."""


def resolve_gap(gap: "str | GapSpec | None") -> GapSpec:
    """A ``GapSpec`` from a preset name, a spec (returned as is) or None (the ``none`` world)."""
    if gap is None:
        return GAP_PRESETS["none"]
    if isinstance(gap, GapSpec):
        return gap
    if isinstance(gap, str):
        return GapSpec.preset(gap)
    raise ValueError(f"gap must be a preset name {list(GAP_PRESETS)}, a GapSpec or None, got {type(gap).__name__}")
