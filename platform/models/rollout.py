"""Run one env episode with a policy and return it in the dataset frame convention, plus its stats."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from simreal.constants import (INFO_OUT_OF_AREA, INFO_SUCCESS, KEY_ACTION, KEY_IS_FIRST, KEY_IS_LAST, KEY_IS_TERMINAL,
                               KEY_REWARD, OBS_IMAGE)

# policy(obs, is_first, state) -> (action (A,), state)
Policy = Callable[[dict[str, np.ndarray], bool, Any], tuple[np.ndarray, Any]]


@dataclass
class EpisodeStats:
    """Summary of one episode; ``out_of_area`` and ``success`` are read from the final step's info."""

    return_: float
    length_steps: int
    terminated: bool
    out_of_area: bool
    success: bool


def episode_seed(seed: int, stream: int, index: int) -> int:
    """Independent per-episode reset seeds: stream 0 prefill, 1 training, 2 evaluation, 3 evaluate command."""
    return int(np.random.SeedSequence([seed, stream, index]).generate_state(1)[0])


def random_policy(action_space: gym.spaces.Box, seed: int) -> Policy:
    """Uniform random actions from ``action_space``, seeded."""
    action_space.seed(seed)

    def policy(obs: dict[str, np.ndarray], is_first: bool, state: Any) -> tuple[np.ndarray, Any]:
        return np.asarray(action_space.sample(), np.float32), None

    return policy


def run_episode(env: gym.Env, policy: Policy, seed: int,
                on_step: Callable[[Any, dict[str, np.ndarray], float, bool, bool, dict], None] | None = None,
                on_reset: Callable[[dict[str, np.ndarray], dict], None] | None = None,
                ) -> tuple[dict[str, np.ndarray], EpisodeStats]:
    """Reset with ``seed`` and step until termination or truncation.

    Returns the episode (image (N+1, H, W, 3), action (N+1, A), reward, is_first,
    is_last, is_terminal (N+1,)) and its stats. ``on_reset`` / ``on_step`` see the
    raw gymnasium results (for recording datasets).
    """
    obs, info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(obs, info)
    action_dim = int(np.prod(env.action_space.shape))
    images = [np.asarray(obs[OBS_IMAGE])]
    actions = [np.zeros(action_dim, np.float32)]
    rewards = [0.0]
    terminated = truncated = False
    state: Any = None
    is_first = True
    while not (terminated or truncated):
        action, state = policy(obs, is_first, state)
        is_first = False
        action = np.asarray(action, np.float32).reshape(action_dim)
        obs, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(action, obs, float(reward), bool(terminated), bool(truncated), info)
        images.append(np.asarray(obs[OBS_IMAGE]))
        actions.append(action)
        rewards.append(float(reward))
    n = len(images)
    is_first_arr = np.zeros(n, bool)
    is_first_arr[0] = True
    is_last = np.zeros(n, bool)
    is_last[-1] = True
    is_terminal = np.zeros(n, bool)
    is_terminal[-1] = bool(terminated)
    episode = {"image": np.stack(images), KEY_ACTION: np.stack(actions), KEY_REWARD: np.asarray(rewards, np.float32),
               KEY_IS_FIRST: is_first_arr, KEY_IS_LAST: is_last, KEY_IS_TERMINAL: is_terminal}
    stats = EpisodeStats(return_=float(np.sum(rewards)), length_steps=n - 1, terminated=bool(terminated),
                         out_of_area=bool(info.get(INFO_OUT_OF_AREA, False)), success=bool(info.get(INFO_SUCCESS, False)))
    return episode, stats
