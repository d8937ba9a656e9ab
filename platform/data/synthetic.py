"""Deterministic synthetic episodes for tests and benchmarks (no simulator needed).

The images look roughly like a render: a flat table colour with a moving
square "end effector" and a fixed "cube", plus a little per-pixel noise, so
video sizes and codec speed resemble real camera streams.
"""

from __future__ import annotations

import numpy as np

from simreal import constants as C


def synthetic_episode(
    seed: int,
    num_steps: int,
    *,
    action_dim: int = 3,
    image_shape: tuple[int, int, int] = (64, 64, 3),
    terminated: bool = False,
    pixel_noise_levels: int = 8,
) -> dict[str, np.ndarray]:
    """An episode of ``num_steps`` env steps (``num_steps + 1`` frames) that obeys the frame convention.

    The same ``seed`` always gives the same arrays. ``terminated`` marks the
    last frame terminal and out of area (else the episode is truncated).
    ``pixel_noise_levels`` is the amplitude of uniform per-pixel noise.
    """
    if num_steps < 0:
        raise ValueError(f"num_steps: expected >= 0, got {num_steps}")
    rng = np.random.default_rng(seed)
    T = num_steps + 1
    H, W, _ = image_shape
    actions = rng.uniform(-1, 1, (T, action_dim)).astype(np.float32)
    actions[0] = 0.0
    ee = np.cumsum(np.vstack([rng.uniform(-0.1, 0.1, (1, 3)), 0.005 * np.pad(actions, ((0, 0), (0, 3 - action_dim)))[1:]]), axis=0)
    ee = (ee + np.array([0.5, 0.0, 0.2])).astype(np.float32)  # (T, 3) metres
    joints = rng.normal(0.0, 0.5, (T, 7)).astype(np.float32)
    rewards = rng.uniform(0, 0.8, T).astype(np.float32)
    rewards[0] = 0.0
    frame = np.arange(T)

    image = np.empty((T, H, W, 3), np.uint8)
    table = np.array([120, 110, 90], np.int16)
    cube_rc = rng.integers(8, min(H, W) - 8, size=2)
    for t in range(T):
        img = np.broadcast_to(table, (H, W, 3)).copy()
        img[cube_rc[0] - 3 : cube_rc[0] + 3, cube_rc[1] - 3 : cube_rc[1] + 3] = (200, 30, 30)
        r = int(np.clip((ee[t, 0] - 0.5) * 200 + H / 2, 4, H - 5))
        c = int(np.clip(ee[t, 1] * 200 + W / 2, 4, W - 5))
        img[r - 4 : r + 4, c - 4 : c + 4] = (230, 230, 230)
        img += rng.integers(0, pixel_noise_levels + 1, (H, W, 3), dtype=np.int16) if pixel_noise_levels else 0
        image[t] = np.clip(img, 0, 255)

    last = frame == T - 1
    return {
        C.KEY_IMAGE: image,
        C.KEY_ACTION: actions,
        C.KEY_STATE: np.concatenate([ee, joints], axis=1),
        C.KEY_REWARD: rewards,
        C.KEY_IS_FIRST: frame == 0,
        C.KEY_IS_LAST: last,
        C.KEY_IS_TERMINAL: last & terminated,
        C.KEY_SUCCESS: rewards > 0.75,
        C.KEY_OUT_OF_AREA: last & terminated,
        C.KEY_EE_POS_TRUE: ee + rng.normal(0, 1e-3, ee.shape).astype(np.float32),
        C.KEY_CUBE_POS_TRUE: np.tile(rng.uniform(-0.1, 0.1, 3).astype(np.float32), (T, 1)),
        C.KEY_GOAL_POS: np.tile(np.array([0.5, 0.0, 0.1], np.float32), (T, 1)),
    }
