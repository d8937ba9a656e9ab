"""DayDreaming world model and actor-critic, the DreamerV2 and DrQ-v2 baselines, replay, training and evaluation.

Public API::

    from simreal.models import get_preset, make_agent, Replay, TrainArgs, run_train, EvalArgs, run_evaluate, load_policy

The names load on first use (PEP 562), so that importing the networks alone (``simreal.models.nets``, as
benchmarks/train.py does on a GPU machine) needs only torch and numpy, not the envs' and datasets' packages.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "make_agent": "agents",
    "AGENT_NAMES": "config", "PRESET_NAMES": "config", "BehaviorConfig": "config", "Config": "config",
    "DrQConfig": "config", "LoopConfig": "config", "WorldModelConfig": "config", "get_preset": "config",
    "DreamerAgent": "dreamer", "DrQV2Agent": "drqv2",
    "EvalArgs": "evaluate", "load_policy": "evaluate", "run_evaluate": "evaluate",
    "Replay": "replay",
    "TrainArgs": "train", "run_train": "train",  # the loop itself is simreal.models.train.train (the module's name)
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
