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
