"""Render Reach-sim with the end effector driven to the goal (0.54, +0.04, 0.18) and to its y mirror (0.54, -0.04, 0.18),
and compare the two camera images (plain and horizontally mirrored). Writes /tmp/ymirror.png.

    python3 scripts/reach_goal_views.py            # the reach camera (scene.REACH_CAMERA)
    python3 scripts/reach_goal_views.py --front    # the front camera reach used before (scene.DEFAULT_CAMERA)
"""
import sys
import numpy as np
from simreal import constants as C
from simreal import scene
from simreal.envs import PandaTaskEnv
from simreal.tasks import REACH
import dataclasses
task = dataclasses.replace(REACH, camera=scene.DEFAULT_CAMERA) if "--front" in sys.argv else REACH
env = PandaTaskEnv(task, "sim")
CAM = env.camera
imgs = {}
for y in (0.04, -0.04):
    obs, info = env.reset(seed=3)
    target = np.array([0.54, y, 0.18])
    for _ in range(120):
        a = np.clip(0.6 * (target - obs[C.OBS_EE_POS]) / 0.005, -1, 1).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
    imgs[y] = obs[C.OBS_IMAGE].astype(float)
    print(y, "EE", np.round(obs[C.OBS_EE_POS], 3), "reward", round(float(r), 3), "px of EE", np.round(CAM.project(obs[C.OBS_EE_POS]), 1))
d = np.abs(imgs[0.04] - imgs[-0.04]).mean(-1)
print("mean |diff| over image", d.mean().round(2), "pixels differing > 20:", int((d > 20).sum()), "of", d.size)
mir = np.abs(imgs[0.04] - imgs[-0.04][:, ::-1]).mean(-1)
print("vs horizontally mirrored: mean", mir.mean().round(2), "pixels > 20:", int((mir > 20).sum()))
import imageio.v3 as iio
iio.imwrite("/tmp/ymirror.png", np.concatenate([imgs[0.04], imgs[-0.04]], 1).astype(np.uint8).repeat(4, 0).repeat(4, 1))
