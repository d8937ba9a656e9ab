"""EpisodeRecorder: turn gymnasium reset/step results into committed dataset episodes.

Usage (what ``simreal collect`` does)::

    with DatasetWriter(root, action_dim=env.action_space.shape[0], meta=meta) as writer:
        recorder = EpisodeRecorder(writer)
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            recorder.reset(obs, info, seed=seed)
            done = False
            while not done:
                action = policy(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                done = recorder.step(action, obs, reward, terminated, truncated, info) is not None
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np

from simreal import constants as C
from simreal.data.writer import DatasetWriter

log = logging.getLogger(__name__)


def state_from_obs(obs: Mapping[str, Any]) -> np.ndarray:
    """``observation.state`` (10,) float32: ee_pos (3) then joint_pos (7)."""
    for key in (C.OBS_IMAGE, C.OBS_EE_POS, C.OBS_JOINT_POS):
        if key not in obs:
            raise ValueError(f"obs: missing key {key!r}; expected keys {[C.OBS_IMAGE, C.OBS_EE_POS, C.OBS_JOINT_POS]}")
    ee_pos = np.asarray(obs[C.OBS_EE_POS], dtype=np.float32).reshape(-1)
    joint_pos = np.asarray(obs[C.OBS_JOINT_POS], dtype=np.float32).reshape(-1)
    if ee_pos.shape != (3,) or joint_pos.shape != (7,):
        raise ValueError(f"obs: expected {C.OBS_EE_POS} (3,) and {C.OBS_JOINT_POS} (7,), got {ee_pos.shape} and {joint_pos.shape}")
    return np.concatenate([ee_pos, joint_pos])


def _info_value(info: Mapping[str, Any], key: str) -> Any:
    if key not in info:
        raise ValueError(f"info: missing key {key!r}; every simreal env step and reset provides {list(C.INFO_KEYS)}")
    return info[key]


class EpisodeRecorder:
    """Records one gymnasium episode at a time into a :class:`DatasetWriter`.

    :meth:`reset` writes frame 0 (zero action, zero reward, is_first) and
    :meth:`step` one frame per env step; the step that terminates or
    truncates the episode commits it. A :meth:`reset` while an episode is
    still open discards that partial episode (logged), since its end was
    never observed.
    """

    def __init__(self, writer: DatasetWriter, *, policy: str | None = None) -> None:
        """``policy`` labels the recorded episodes in the episodes index (default: the writer's)."""
        self.writer = writer
        self.policy = policy
        self._zero_action = np.zeros(writer.action_dim, np.float32)

    def _add(self, obs: Mapping[str, Any], info: Mapping[str, Any], *, action: np.ndarray, reward: float, first: bool, last: bool, terminal: bool) -> None:
        state = state_from_obs(obs)  # also checks that obs has all three keys
        self.writer.add_frame(
            image=np.asarray(obs[C.OBS_IMAGE]),
            action=action,
            state=state,
            reward=reward,
            is_first=first,
            is_last=last,
            is_terminal=terminal,
            success=bool(_info_value(info, C.INFO_SUCCESS)),
            out_of_area=bool(_info_value(info, C.INFO_OUT_OF_AREA)),
            ee_pos_true=np.asarray(_info_value(info, C.INFO_EE_POS_TRUE), np.float32),
            cube_pos_true=np.asarray(_info_value(info, C.INFO_CUBE_POS_TRUE), np.float32),
            goal_pos=np.asarray(_info_value(info, C.INFO_GOAL_POS), np.float32),
        )

    def reset(self, obs: Mapping[str, Any], info: Mapping[str, Any], seed: int | None = None) -> None:
        """Begin an episode from ``env.reset(seed=seed)``'s ``(obs, info)``."""
        if self.writer.in_episode:
            n = self.writer.discard_episode()
            log.warning("%s: reset() with an episode open; discarded its %d frame(s) (it never ended)", self.writer.root, n)
        self.writer.begin_episode(seed=seed, policy=self.policy)
        self._add(obs, info, action=self._zero_action, reward=0.0, first=True, last=False, terminal=False)

    def step(self, action: Any, obs: Mapping[str, Any], reward: float, terminated: bool, truncated: bool, info: Mapping[str, Any]) -> int | None:
        """Record ``env.step(action)``'s result; returns the committed episode index when the episode ended, else None."""
        if not self.writer.in_episode:
            raise RuntimeError("step() called before reset(): record the reset observation first")
        done = bool(terminated) or bool(truncated)
        self._add(obs, info, action=np.asarray(action, np.float32).reshape(-1), reward=float(reward), first=False, last=done, terminal=bool(terminated))
        return self.writer.end_episode() if done else None
