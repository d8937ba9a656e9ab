"""The gap presets order the paired sim-vs-reality divergence: none < default < hard."""

import numpy as np
import pytest

from simreal import constants as C
from simreal.envs import PandaTaskEnv
from simreal.real_bridge import GapSpec

N_STEPS = 40
SEEDS = (0, 1, 2)


def paired_divergence(task, gap, seeds=SEEDS):
    """Mean final EE distance (m) and mean image difference between sim and reality, same starts and actions."""
    sim, real = PandaTaskEnv(task, "sim"), PandaTaskEnv(task, "real", gap=gap)
    ee_d, img_d = [], []
    try:
        for seed in seeds:
            rng = np.random.default_rng(100 + seed)
            actions = np.clip(rng.normal(0, 0.6, (N_STEPS, sim.action_space.shape[0])), -1, 1).astype(np.float32)
            os_, _ = sim.reset(seed=seed)
            or_, _ = real.reset(seed=seed)
            per_img = [np.abs(os_[C.OBS_IMAGE].astype(float) - or_[C.OBS_IMAGE].astype(float)).mean()]
            for a in actions:
                os_, _, ts, _, is_ = sim.step(a)
                or_, _, tr, _, ir = real.step(a)
                per_img.append(np.abs(os_[C.OBS_IMAGE].astype(float) - or_[C.OBS_IMAGE].astype(float)).mean())
                if ts or tr:
                    break
            ee_d.append(np.linalg.norm(is_[C.INFO_EE_POS_TRUE] - ir[C.INFO_EE_POS_TRUE]))
            img_d.append(np.mean(per_img))
    finally:
        sim.close()
        real.close()
    return float(np.mean(ee_d)), float(np.mean(img_d))


@pytest.fixture(scope="module")
def divergences():
    return {g: paired_divergence("reach", g) for g in ("none", "default", "hard")}


def test_dynamics_divergence_ordered(divergences):
    ee = {g: d[0] for g, d in divergences.items()}
    assert ee["none"] < ee["default"] < ee["hard"], ee


def test_image_difference_ordered(divergences):
    img = {g: d[1] for g, d in divergences.items()}
    assert img["none"] < img["default"] < img["hard"], img


def test_engine_floor_is_real_but_small(divergences):
    ee_none, img_none = divergences["none"]
    assert ee_none > 0.0  # two engines never agree exactly: the floor is measured, not hidden
    assert ee_none < 0.01  # but without a gap they agree within a centimetre after 40 steps


def test_scale_zero_equals_none():
    a = paired_divergence("reach", GapSpec.preset("hard", scale=0.0), seeds=(0,))
    b = paired_divergence("reach", "none", seeds=(0,))
    assert a == b
