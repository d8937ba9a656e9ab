"""DayDreaming world model and actor-critic, the DreamerV2 and DrQ-v2 baselines, replay, training and evaluation.

Public API::

    from simreal.models import get_preset, make_agent, Replay, TrainArgs, run_train, EvalArgs, run_evaluate, load_policy
"""

from .agents import make_agent
from .config import (AGENT_NAMES, PRESET_NAMES, BehaviorConfig, Config, DrQConfig, LoopConfig, WorldModelConfig,
                     get_preset)
from .dreamer import DreamerAgent
from .drqv2 import DrQV2Agent
from .evaluate import EvalArgs, load_policy, run_evaluate
from .replay import Replay
from .train import TrainArgs, run_train, train

__all__ = [
    "AGENT_NAMES", "PRESET_NAMES", "BehaviorConfig", "Config", "DrQConfig", "DreamerAgent", "DrQV2Agent", "EvalArgs",
    "LoopConfig", "Replay", "TrainArgs", "WorldModelConfig", "get_preset", "load_policy", "make_agent", "run_evaluate",
    "run_train", "train",
]
