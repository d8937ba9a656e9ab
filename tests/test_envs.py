"""The six gymnasium ids: API conformance, determinism, paired starts, bad input."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import simreal.envs  # noqa: F401  (registers the ids even without the .pth hook)
from simreal import constants as C
from simreal.envs import ENV_IDS, PandaTaskEnv


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env(env_id):
    env = gym.make(env_id)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_spaces_and_info_keys(env_id):
    env = gym.make(env_id)
    try:
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        task_dim = 3 if "Reach" in env_id else 2
        assert env.action_space.shape == (task_dim,)
        for _ in range(3):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            assert np.isfinite(r) and -0.1 <= r <= 1.0
            assert set(C.INFO_KEYS) <= set(info)
            assert np.all(np.isfinite(obs[C.OBS_EE_POS]))
    finally:
        env.close()


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    images, rewards, ee = [obs[C.OBS_IMAGE]], [], [obs[C.OBS_EE_POS]]
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        images.append(obs[C.OBS_IMAGE])
        rewards.append(r)
        ee.append(obs[C.OBS_EE_POS])
        if term or trunc:
            break
    return np.stack(images), np.array(rewards), np.stack(ee)


@pytest.mark.parametrize("world", C.WORLDS)
@pytest.mark.parametrize("task", ["reach", "push"])
def test_same_seed_same_episode(task, world):
    rng = np.random.default_rng(0)
    env_a = PandaTaskEnv(task, world)
    env_b = PandaTaskEnv(task, world)
    try:
        actions = rng.uniform(-1, 1, (15, env_a.action_space.shape[0])).astype(np.float32)
        ia, ra, ea = _rollout(env_a, 11, actions)
        ib, rb, eb = _rollout(env_b, 11, actions)
        np.testing.assert_array_equal(ia, ib)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ea, eb)
        # and a different seed gives a different start
        ic, _, _ = _rollout(env_a, 12, actions[:1])
        assert not np.array_equal(ia[0], ic[0])
    finally:
        env_a.close()
        env_b.close()


@pytest.mark.parametrize("task", ["reach", "position", "push"])
def test_same_seed_same_initial_state_in_both_worlds(task):
    sim, real = PandaTaskEnv(task, "sim"), PandaTaskEnv(task, "real", gap="default")
    try:
        for seed in range(5):
            _, info_s = sim.reset(seed=seed)
            _, info_r = real.reset(seed=seed)
            s, r = sim.initial_state, real.initial_state
            np.testing.assert_array_equal(s.ee_pos_m, r.ee_pos_m)
            np.testing.assert_array_equal(s.goal_pos_m, r.goal_pos_m)
            if s.cube_pos_m is not None:
                np.testing.assert_array_equal(s.cube_pos_m, r.cube_pos_m)
            # Both engines put the EE where it was asked (within 2 mm of the drawn start).
            assert np.linalg.norm(info_s[C.INFO_EE_POS_TRUE] - s.ee_pos_m) < 2e-3
            assert np.linalg.norm(info_r[C.INFO_EE_POS_TRUE] - r.ee_pos_m) < 2e-3
    finally:
        sim.close()
        real.close()


def test_out_of_area_terminates_with_penalty():
    env = PandaTaskEnv("position", "sim")
    try:
        env.reset(seed=0)
        for t in range(200):
            obs, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
            if term:
                break
        assert term and not trunc
        assert r == pytest.approx(-0.1)
        assert info[C.INFO_OUT_OF_AREA]
        # The safety box (area + 3 cm) still holds the true EE.
        lo, hi = env.bounds.safety_lo_m, env.bounds.safety_hi_m
        assert np.all(info[C.INFO_EE_POS_TRUE] >= lo - 1e-3) and np.all(info[C.INFO_EE_POS_TRUE] <= hi + 1e-3)
    finally:
        env.close()


def test_truncation_at_max_steps():
    env = PandaTaskEnv("reach", "sim", max_episode_steps=5)
    try:
        env.reset(seed=0)
        for t in range(5):
            _, _, term, trunc, _ = env.step(np.zeros(3, np.float32))
        assert trunc and not term
    finally:
        env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(task="lift"), "unknown task 'lift'.*reach"),
        (dict(task="reach", world="moon"), "unknown world 'moon'"),
        (dict(task="reach", image_size=0), "image_size must be a positive"),
        (dict(task="reach", image_size=-64), "image_size must be a positive"),
        (dict(task="reach", world="real", gap="extreme"), "extreme.*none.*mild.*default.*hard"),
        (dict(task="reach", world="sim", gap="default"), "real world only"),
    ],
)
def test_bad_arguments_raise_clear_value_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PandaTaskEnv(**kwargs)


def test_negative_gap_scale_is_rejected():
    from simreal.real_bridge import GapSpec

    with pytest.raises(ValueError, match="scale"):
        GapSpec.preset("default", scale=-1.0)


def test_bad_actions_raise_clear_value_errors():
    env = PandaTaskEnv("reach", "sim")
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"shape \(3,\)"):
            env.step(np.zeros(2))
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([np.nan, 0, 0]))
    finally:
        env.close()


def test_gym_make_accepts_gap_kwarg():
    from simreal.real_bridge import GapSpec

    env = gym.make("simreal/Push-real-v0", gap=GapSpec.preset("mild", scale=0.5))
    try:
        obs, _ = env.reset(seed=0)
        assert obs[C.OBS_IMAGE].shape == (64, 64, 3)
    finally:
        env.close()


# -- the task cameras ------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["reach", "position", "push"])
def test_each_task_camera_covers_its_motion_area_with_room_for_the_crop(task):
    """Every corner of the motion area projects inside the image, at least the contrastive crop's 4 px from the edge."""
    from simreal.tasks import get_task

    spec = get_task(task)
    lo, hi = np.asarray(spec.area_lo_m), np.asarray(spec.area_hi_m)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    uv = spec.camera.project(corners)
    assert uv.min() >= 4.0 and uv.max() <= 60.0, f"{task}: area corners at {np.round(uv, 1).tolist()} px"


@pytest.mark.parametrize("world", C.WORLDS)
def test_reach_is_rendered_from_the_reach_camera(world):
    env = PandaTaskEnv("reach", world, gap="none" if world == C.WORLD_REAL else None)
    try:
        from simreal import scene

        assert env.camera == scene.REACH_CAMERA != scene.DEFAULT_CAMERA
        assert env.bridge.bridge.camera == env.camera
    finally:
        env.close()


def _images_at_goal_and_its_y_mirror(camera):
    from simreal import tasks
    from simreal.envs import make_bridge

    bridge = make_bridge(C.WORLD_SIM, tasks.REACH, camera)
    images = []
    with bridge:
        for y in (1.0, -1.0):
            goal = np.array(tasks.REACH.goal_pos_m) * np.array([1.0, y, 1.0])
            bridge.reset_scene(tasks.InitialState(ee_pos_m=goal, goal_pos_m=goal, cube_pos_m=None))
            images.append(bridge.get_observation()[C.OBS_IMAGE].astype(float))
    return images


def test_reach_camera_tells_the_goal_from_its_y_mirror():
    """Reach has no visual goal: the EE's y must be readable, not lost in a left-right mirror of the arm.

    Seen from the front (DEFAULT_CAMERA), the view with the EE at the goal is nearly the mirror image of the
    view at the goal's y mirror; from the reach camera it is not.
    """
    from simreal import scene

    def mirror_ratio(camera):
        at_goal, at_mirror = _images_at_goal_and_its_y_mirror(camera)
        plain = np.abs(at_goal - at_mirror).mean()
        mirrored = np.abs(at_goal - at_mirror[:, ::-1]).mean()
        assert plain > 3.0, "the two views barely differ: is the arm in view?"
        return mirrored / plain

    assert mirror_ratio(scene.DEFAULT_CAMERA) < 0.6  # the front view: a near mirror (the failure this guards)
    assert mirror_ratio(scene.REACH_CAMERA) > 0.8
