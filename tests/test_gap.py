"""``GapSpec``: validation, presets, scale, serialisation, the dynamics/visual split, and what reality looks like."""

from __future__ import annotations

import colorsys
import dataclasses
import json

import numpy as np
import pytest

from simreal import scene, tasks
from simreal.real_bridge import GAP_PRESETS, GapSpec, MujocoBridge, resolve_gap
from simreal.real_bridge.gap import CUBE_HUE_LIMIT_DEG, DYNAMICS_FIELDS, SURFACE_MAX_SATURATION, VISUAL_FIELDS

PRESET_ORDER = ("none", "mild", "default", "hard")

_MODEL_FIELDS = (
    "dof_damping",
    "dof_armature",
    "dof_frictionloss",
    "body_mass",
    "body_inertia",
    "body_gravcomp",
    "actuator_gainprm",
    "actuator_biasprm",
    "geom_rgba",
    "geom_friction",
    "geom_matid",
    "cam_pos",
    "cam_quat",
    "cam_fovy",
    "light_dir",
    "light_diffuse",
    "light_specular",
)


def _model_params(bridge: MujocoBridge) -> dict[str, np.ndarray]:
    m = bridge.model
    out = {f: np.array(getattr(m, f)) for f in _MODEL_FIELDS}
    out["ntex"] = np.array(m.ntex)
    return out


def _images(gap, task=tasks.PUSH, n_states: int = 2, gap_seed: int = 0) -> np.ndarray:
    """Reset images (n, 64, 64, 3) of reality under ``gap`` for fixed states and a fixed noise seed."""
    bridge = MujocoBridge(task, gap=gap, gap_seed=gap_seed)
    rng = np.random.default_rng(5)
    out = []
    with bridge:
        for _ in range(n_states):
            bridge.set_noise_seed(3)
            bridge.reset_scene(task.sample_initial_state(rng))
            out.append(bridge.get_observation()["image"])
    return np.stack(out)


# -- validation -------------------------------------------------------------------------------


def test_unknown_preset_names_the_allowed_ones():
    with pytest.raises(ValueError) as e:
        GapSpec.preset("extreme")
    for name in PRESET_ORDER:
        assert repr(name) in str(e.value)
    with pytest.raises(ValueError, match="extreme"):
        resolve_gap("extreme")


def test_negative_scale_is_rejected_naming_the_field():
    with pytest.raises(ValueError, match=r"GapSpec\.scale"):
        GapSpec.preset("default", scale=-0.5)
    with pytest.raises(ValueError, match=r"GapSpec\.scale"):
        GapSpec(scale=float("nan"))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"joint_damping_rel": -0.1}, "joint_damping_rel"),
        ({"link_mass_rel": 0.6, "scale": 2.0}, "link_mass_rel"),  # a factor 1 + 1.2 u could reach zero
        ({"latency_steps": 1.5}, "latency_steps"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"jpeg_quality": 50, "scale": 3.0}, "jpeg_quality"),  # 100 - 3 * 50 < 1
        ({"cube_hue_jitter_deg": 6.0, "scale": 2.0}, "cube_hue_jitter_deg"),  # 12 deg > the 10 deg limit
        ({"pixel_noise_std": float("inf")}, "pixel_noise_std"),
    ],
)
def test_bad_knob_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"GapSpec\.{field}"):
        GapSpec(**kwargs)


def test_resolve_gap():
    assert resolve_gap(None) == GAP_PRESETS["none"]
    assert resolve_gap("hard") == GAP_PRESETS["hard"]
    spec = GapSpec.preset("mild", scale=0.5)
    assert resolve_gap(spec) is spec
    with pytest.raises(ValueError, match="gap must be"):
        resolve_gap(3.0)


# -- presets and scale ------------------------------------------------------------------------


def test_presets_are_ordered_knob_by_knob():
    for a, b in zip(PRESET_ORDER, PRESET_ORDER[1:]):
        for f in DYNAMICS_FIELDS + VISUAL_FIELDS:
            dev_a = abs(GAP_PRESETS[a].effective(f) - GapSpec().effective(f))
            dev_b = abs(GAP_PRESETS[b].effective(f) - GapSpec().effective(f))
            assert dev_a <= dev_b, f"{f}: {a} deviates more than {b}"
    assert GAP_PRESETS["none"].is_none and not GAP_PRESETS["mild"].is_none


def test_scale_multiplies_every_deviation_and_draws_are_scale_stable():
    full = GapSpec.preset("hard").sample(np.random.default_rng(4))
    half = GapSpec.preset("hard", scale=0.5).sample(np.random.default_rng(4))
    np.testing.assert_allclose(half.joint_damping_factor - 1.0, 0.5 * (full.joint_damping_factor - 1.0), atol=1e-12)
    np.testing.assert_allclose(half.camera_pos_offset_m, 0.5 * full.camera_pos_offset_m, atol=1e-12)
    assert half.pixel_noise_std == 0.5 * full.pixel_noise_std
    assert half.jpeg_quality == 80 and full.jpeg_quality == 60  # 100 - 0.5 * (100 - 60)
    assert GapSpec(latency_steps=1, scale=0.5).effective("latency_steps") == 1  # rounded half up
    assert GapSpec(latency_steps=1, scale=0.4).effective("latency_steps") == 0


def test_scale_zero_is_the_none_world_exactly():
    """Same GapSample, the same compiled model parameters, and the same images."""
    zero, none = GapSpec.preset("hard", scale=0.0), GAP_PRESETS["none"]
    assert zero.is_none
    assert zero.sample(np.random.default_rng(0)).equals(none.sample(np.random.default_rng(0)))
    pz, pn = _model_params(MujocoBridge(tasks.PUSH, gap=zero)), _model_params(MujocoBridge(tasks.PUSH, gap=none))
    for k in pz:
        np.testing.assert_array_equal(pz[k], pn[k], err_msg=k)
    np.testing.assert_array_equal(_images(zero), _images(none))


# -- serialisation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec",
    [*GAP_PRESETS.values(), GapSpec.preset("hard", scale=0.37), GAP_PRESETS["default"].visual_only(),
     GapSpec(name="odd", joint_damping_rel=0.1 + 0.2, camera_pos_offset_max_m=1e-3 / 3.0)],
    ids=lambda s: s.name,
)
def test_to_dict_from_dict_round_trip_through_json(spec):
    back = GapSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert back == spec
    assert back.sample(np.random.default_rng(1)).equals(spec.sample(np.random.default_rng(1)))


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown keys"):
        GapSpec.from_dict({**GAP_PRESETS["mild"].to_dict(), "gravity": 9.81})


# -- the dynamics / visual split ----------------------------------------------------------------------


def test_dynamics_only_and_visual_only_split():
    spec = GAP_PRESETS["default"]
    dyn, vis = spec.dynamics_only(), spec.visual_only()
    assert all(dyn.effective(f) == GapSpec().effective(f) for f in VISUAL_FIELDS)
    assert all(vis.effective(f) == GapSpec().effective(f) for f in DYNAMICS_FIELDS)
    assert all(dyn.effective(f) == spec.effective(f) for f in DYNAMICS_FIELDS)
    assert all(vis.effective(f) == spec.effective(f) for f in VISUAL_FIELDS)
    assert dyn.name == "default/dynamics" and vis.name == "default/visual"

    dyn_p, vis_p, none_p = (_model_params(MujocoBridge(tasks.PUSH, gap=g)) for g in (dyn, vis, "none"))
    # Dynamics-only: the dynamics parameters changed, every visual one did not.
    assert not np.array_equal(dyn_p["dof_damping"], none_p["dof_damping"])
    for k in ("geom_rgba", "cam_pos", "cam_quat", "light_dir", "ntex"):
        np.testing.assert_array_equal(dyn_p[k], none_p[k], err_msg=k)
    # Visual-only: the reverse.
    for k in ("dof_damping", "dof_armature", "dof_frictionloss", "body_mass", "actuator_gainprm", "geom_friction"):
        np.testing.assert_array_equal(vis_p[k], none_p[k], err_msg=k)
    assert not np.array_equal(vis_p["cam_pos"], none_p["cam_pos"])
    # At the reset pose (a teleport, so dynamics play no part) dynamics-only looks exactly like none.
    np.testing.assert_array_equal(_images(dyn), _images("none"))
    assert np.abs(_images(vis).astype(int) - _images("none").astype(int)).mean() > 1.0


# -- what reality looks like ------------------------------------------------------------------------


def test_presets_are_ordered_in_image_difference_from_none():
    ref = _images("none").astype(float)
    diff = {g: float(np.abs(_images(g).astype(float) - ref).mean()) for g in PRESET_ORDER}
    assert diff["none"] == 0.0
    assert diff["none"] < diff["mild"] < diff["default"] < diff["hard"], diff


def test_cube_hue_stays_red_under_hard():
    """Across 200 worlds of `hard` (and at the largest scale it allows) the cube's hue stays within ±10° of red."""
    spec_max = GapSpec.preset("hard", scale=CUBE_HUE_LIMIT_DEG / GAP_PRESETS["hard"].cube_hue_jitter_deg)
    for spec in (GAP_PRESETS["hard"], spec_max):
        for seed in range(200):
            rgb = spec.sample(np.random.default_rng(seed)).cube_rgb
            h, s, v = colorsys.rgb_to_hsv(*rgb)
            hue_deg = min(h, 1.0 - h) * 360.0
            assert hue_deg <= CUBE_HUE_LIMIT_DEG + 1e-9, f"seed {seed}: hue {hue_deg:.2f} deg"


def _project_with_true_camera(bridge: MujocoBridge, opoint_m: np.ndarray) -> np.ndarray:
    """Pixel (u, v) of a world point through reality's actual (gap-offset) camera, not the nominal CameraSpec."""
    cid = bridge.layout.camera_id
    oRcv = bridge.data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # MuJoCo (-z forward) -> OpenCV
    p_cam = (np.asarray(opoint_m) - bridge.data.cam_xpos[cid]) @ oRcv
    cam = bridge.camera
    f_px = 0.5 * cam.height_px / np.tan(np.radians(bridge.model.cam_fovy[cid]) / 2.0)
    return np.array([f_px * p_cam[0] / p_cam[2] + cam.width_px / 2.0, f_px * p_cam[1] / p_cam[2] + cam.height_px / 2.0])


@pytest.mark.parametrize("gap_seed", range(4))
def test_cube_is_segmentable_under_hard(gap_seed):
    """The push reward's HSV segmentation finds the cube in hard worlds, where reality's own camera sees it.

    (Against the nominal camera the centroid is off by up to ~8 px under hard: that calibration error is the gap.)
    """
    bridge = MujocoBridge(tasks.PUSH, gap="hard", gap_seed=gap_seed)
    rng = np.random.default_rng(gap_seed)
    with bridge:
        for _ in range(3):
            # push, not position: its EE starts behind the cube, never over it, so the cube is never hidden
            bridge.reset_scene(tasks.PUSH.sample_initial_state(rng))
            centroid = tasks.cube_centroid_px(bridge.get_observation()["image"])
            assert centroid is not None, "cube not segmented"
            expected = _project_with_true_camera(bridge, bridge.ground_truth()["cube_pos_true"])
            assert np.linalg.norm(centroid - expected) < 3.0, f"centroid {centroid} vs projection {expected}"


@pytest.mark.parametrize("gap_seed", range(4))
def test_nothing_but_the_cube_is_segmented_as_red_under_hard(gap_seed):
    """Reach has no cube: in hard worlds (orange-ish tables, bright light, JPEG) the segmentation finds nothing."""
    for seed in range(200):
        sample = GAP_PRESETS["hard"].sample(np.random.default_rng(seed))
        for rgb in (sample.table_rgb, sample.robot_rgb):
            assert colorsys.rgb_to_hsv(*rgb)[1] <= SURFACE_MAX_SATURATION + 1e-9
    bridge = MujocoBridge(tasks.REACH, gap="hard", gap_seed=gap_seed)
    rng = np.random.default_rng(gap_seed)
    with bridge:
        for _ in range(3):
            bridge.reset_scene(tasks.REACH.sample_initial_state(rng))
            assert tasks.cube_centroid_px(bridge.get_observation()["image"]) is None


def test_sensor_gap_is_identity_when_off_and_seeded_when_on():
    img = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    off = GAP_PRESETS["none"].sample(np.random.default_rng(0))
    assert off.apply_sensor_gap(img, np.random.default_rng(0)) is img
    on = GAP_PRESETS["default"].sample(np.random.default_rng(0))
    a = on.apply_sensor_gap(img, np.random.default_rng(9))
    b = on.apply_sensor_gap(img, np.random.default_rng(9))
    c = on.apply_sensor_gap(img, np.random.default_rng(10))
    assert a.shape == img.shape and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_gap_sample_summary_is_json():
    summary = GAP_PRESETS["hard"].sample(np.random.default_rng(0)).summary()
    json.dumps(summary)
    assert len(summary["joint_damping_factor"]) == 7
    assert dataclasses.is_dataclass(GAP_PRESETS["hard"])
