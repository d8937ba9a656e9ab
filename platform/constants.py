"""Names shared by every layer: observation keys, dataset feature keys, and the axis order.

Axis order. Every batched tensor in simreal is batch-major: ``(B, T, ...)`` for
sequences and ``(B, ...)`` for single steps. Images are ``(H, W, 3)`` uint8 in
environments and datasets, and ``(B, T, 3, H, W)`` float in models.
"""

from __future__ import annotations

# Environment observation keys (gymnasium Dict space).
OBS_IMAGE = "image"  # uint8 (H, W, 3), H = W = 64 by default
OBS_EE_POS = "ee_pos"  # float32 (3,), world frame, metres, FK on measured joints
OBS_JOINT_POS = "joint_pos"  # float32 (7,), radians

# `info` keys every env step and reset provides.
INFO_SUCCESS = "success"
INFO_OUT_OF_AREA = "out_of_area"
INFO_EE_POS_TRUE = "ee_pos_true"  # (3,) metres, the engine's own EE position
INFO_CUBE_POS_TRUE = "cube_pos_true"  # (3,) metres, NaN where the task has no cube
INFO_GOAL_POS = "goal_pos"  # (3,) metres
INFO_CUBE_START_POS = "cube_start_pos"  # (3,) at reset only: where the scene script placed the cube
INFO_KEYS = (INFO_SUCCESS, INFO_OUT_OF_AREA, INFO_EE_POS_TRUE, INFO_CUBE_POS_TRUE, INFO_GOAL_POS)

# Dataset (LeRobot v3) per-frame feature keys.
#
# Frame convention (Dreamer style, so replay needs no shifting): an episode of
# N env steps is stored as N + 1 frames. Frame 0 is the reset observation with
# a zero action, zero reward and is_first = True. Frame t > 0 holds the
# observation reached by env step t, the action a_{t-1} that led to it (in the
# env's normalised [-1, 1] units) and the reward of that step. The last frame
# has is_last = True, and is_terminal = True when the episode terminated (out
# of area) rather than being truncated.
KEY_ACTION = "action"
KEY_STATE = "observation.state"  # concat(ee_pos (3), joint_pos (7)) -> (10,)
KEY_IMAGE = "observation.images.front"  # the one camera; stored as video
KEY_REWARD = "reward"
KEY_IS_FIRST = "is_first"
KEY_IS_LAST = "is_last"
KEY_IS_TERMINAL = "is_terminal"
KEY_SUCCESS = "success"
KEY_OUT_OF_AREA = "out_of_area"
KEY_EE_POS_TRUE = "ee_pos_true"
KEY_CUBE_POS_TRUE = "cube_pos_true"
KEY_GOAL_POS = "goal_pos"
KEY_EPISODE_INDEX = "episode_index"
KEY_FRAME_INDEX = "frame_index"
KEY_INDEX = "index"
KEY_TIMESTAMP = "timestamp"
KEY_TASK_INDEX = "task_index"

STATE_NAMES = ("ee_x", "ee_y", "ee_z") + tuple(f"joint_{i}" for i in range(1, 8))

# Worlds.
WORLD_SIM = "sim"
WORLD_REAL = "real"
WORLDS = (WORLD_SIM, WORLD_REAL)
