"""Build an agent by name: 'daydreaming', 'dreamerv2' or 'drqv2'."""

from __future__ import annotations

from .agent_base import Agent
from .config import AGENT_NAMES, Config
from .dreamer import DreamerAgent
from .drqv2 import DrQV2Agent


def make_agent(name: str, cfg: Config, action_dim: int, image_hw: tuple[int, int] = (64, 64)) -> Agent:
    """A fresh agent of kind ``name`` for actions of size ``action_dim`` and images ``image_hw``."""
    if name == "daydreaming":
        return DreamerAgent(cfg.world_model, cfg.behavior, action_dim, "contrastive", image_hw)
    if name == "dreamerv2":
        return DreamerAgent(cfg.world_model, cfg.behavior, action_dim, "reconstruction", image_hw)
    if name == "drqv2":
        return DrQV2Agent(cfg.drq, action_dim, image_hw)
    raise ValueError(f"agent must be one of {AGENT_NAMES}, got {name=}")
