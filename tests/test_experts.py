"""The scripted experts succeed on >= 90% of 20 seeded episodes, every task, both worlds, gap default."""

import numpy as np
import pytest

from simreal import constants as C
from simreal.envs import PandaTaskEnv
from simreal.study.demo import run_expert_episode

N_EPISODES = 20


@pytest.mark.parametrize("world", C.WORLDS)
@pytest.mark.parametrize("task", ["reach", "position", "push"])
def test_expert_success_rate(task, world):
    env = PandaTaskEnv(task, world, gap="default" if world == C.WORLD_REAL else None)
    try:
        results = [run_expert_episode(env, task, seed, keep_frames=False) for seed in range(N_EPISODES)]
    finally:
        env.close()
    success = np.mean([r.success for r in results])
    assert not any(r.out_of_area for r in results)
    assert success >= 0.9, f"{task}/{world}: expert success {success:.0%} over {N_EPISODES} episodes"
    # The expert earns a real return: far above what standing still earns.
    assert np.mean([r.episode_return for r in results]) > 100
