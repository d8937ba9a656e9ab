"""SafetyLayer under fuzzed commands, on both real engines."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simreal import constants as C
from simreal.envs import PandaTaskEnv
from simreal.real_bridge.bridge import ACTION_EE_VEL

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
special = st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0])
component = st.one_of(finite, special, st.floats(-0.2, 0.2))
good_vec = st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3)
command = st.one_of(
    good_vec,  # plausible, often above the speed limit
    st.lists(component, min_size=3, max_size=3),  # NaN / inf / huge mixed in
    st.lists(finite, min_size=0, max_size=6).filter(lambda v: len(v) != 3),  # wrong shape
    st.just("fast"),  # not numeric
    st.none(),
)

_ENVS = {}


def _env(world):
    if world not in _ENVS:
        _ENVS[world] = PandaTaskEnv("reach", world)
    return _ENVS[world]


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


@pytest.mark.parametrize("world", C.WORLDS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(commands=st.lists(command, min_size=5, max_size=25), seed=st.integers(0, 1000))
def test_ee_never_leaves_safety_box(world, commands, seed):
    env = _env(world)
    env.reset(seed=seed)
    safety = env.bridge
    lo, hi = safety.safety_lo_m, safety.safety_hi_m
    for cmd in commands:
        try:
            v = np.asarray(cmd, dtype=np.float64)
            well_formed = v.shape == (3,) and np.all(np.isfinite(v))
        except (TypeError, ValueError):
            well_formed = False
        if well_formed:
            applied = safety.send_action({ACTION_EE_VEL: v})
            assert np.all(np.abs(applied[ACTION_EE_VEL]) <= safety.max_speed_m_s + 1e-12)
        else:
            with pytest.raises(ValueError, match=ACTION_EE_VEL):
                safety.send_action({ACTION_EE_VEL: cmd})
        ee_true = safety.ground_truth()["ee_pos_true"]
        assert np.all(ee_true >= lo) and np.all(ee_true <= hi), f"EE {ee_true} left the box [{lo}, {hi}]"


@pytest.mark.parametrize("world", C.WORLDS)
def test_pushing_into_every_wall_is_stopped_and_recorded(world):
    env = _env(world)
    safety = env.bridge
    lo, hi = safety.safety_lo_m, safety.safety_hi_m
    for axis in range(3):
        for sign in (-1.0, 1.0):
            env.reset(seed=axis)
            before = safety.events["box_clamp"]
            v = np.zeros(3)
            v[axis] = sign * 0.05
            for _ in range(60):  # 60 steps x 5 mm = 30 cm, longer than any box side
                safety.send_action({ACTION_EE_VEL: v})
            ee = safety.ground_truth()["ee_pos_true"]
            assert np.all(ee >= lo) and np.all(ee <= hi)
            wall = hi[axis] if sign > 0 else lo[axis]
            assert abs(ee[axis] - wall) < 0.02, f"stopped {abs(ee[axis] - wall) * 1000:.0f} mm from the wall"
            assert safety.events["box_clamp"] > before


def test_malformed_action_dicts():
    env = _env(C.WORLD_SIM)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="dict with key"):
        env.bridge.send_action([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="dict with key"):
        env.bridge.send_action({"velocity": np.zeros(3)})
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.bridge.send_action({ACTION_EE_VEL: np.zeros((3, 1))})
