"""What every agent offers the training loop: acting with recurrent state, updates, parts, optimizer state."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from simreal.constants import OBS_IMAGE


def _clip_and_step(optimizer: torch.optim.Optimizer, params: list[nn.Parameter], clip_norm: float) -> torch.Tensor:
    """Clip the global gradient norm of ``params`` and step; returns the pre-clip norm (tensor, no sync)."""
    norm = torch.nn.utils.clip_grad_norm_(params, clip_norm)
    optimizer.step()
    return norm.detach()


class Agent(nn.Module):
    """Base class. Subclasses define :meth:`parts`, :meth:`act`, :meth:`update` and :attr:`optimizers`."""

    name: str = "agent"

    def __init__(self) -> None:
        super().__init__()
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self.frozen: tuple[str, ...] = ()
        self.register_buffer("update_count", torch.zeros((), dtype=torch.long))

    # ----- parts and freezing ------------------------------------------------------------------------------------
    def parts(self) -> dict[str, list[nn.Module]]:
        raise NotImplementedError

    def freeze(self, names: tuple[str, ...]) -> None:
        """Stop gradients and optimizer steps for the named parts (see :meth:`parts`); unknown names raise."""
        parts = self.parts()
        unknown = [n for n in names if n not in parts]
        if unknown:
            raise ValueError(f"freeze: unknown part(s) {unknown}; {self.name} has {sorted(parts)}")
        for n in names:
            for module in parts[n]:
                module.requires_grad_(False)
        self.frozen = tuple(names)
        self._build_optimizers()

    def _build_optimizers(self) -> None:
        raise NotImplementedError

    # ----- acting ------------------------------------------------------------------------------------------------
    def initial_state(self, batch: int) -> Any:
        return None

    def act(self, obs: dict[str, torch.Tensor], is_first: torch.Tensor, state: Any, explore: bool,
            ) -> tuple[torch.Tensor, Any]:
        """obs[image]: uint8 (B, H, W, 3); is_first (B,) bool. Returns action (B, A) in [-1, 1] and the new state."""
        raise NotImplementedError

    @torch.no_grad()
    def act_numpy(self, obs: dict[str, np.ndarray], is_first: bool, state: Any, explore: bool,
                  ) -> tuple[np.ndarray, Any]:
        """Single unbatched env observation -> action (A,) float32, new state."""
        image = torch.from_numpy(np.ascontiguousarray(obs[OBS_IMAGE]))[None]
        first = torch.tensor([is_first])
        action, state = self.act({OBS_IMAGE: image}, first, state, explore)
        return action[0].numpy().astype(np.float32), state

    # ----- updates -----------------------------------------------------------------------------------------------
    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    # ----- checkpoint state --------------------------------------------------------------------------------------
    def optimizer_state(self) -> dict[str, Any]:
        return {k: opt.state_dict() for k, opt in self.optimizers.items()}

    def load_optimizer_state(self, state: dict[str, Any]) -> None:
        missing = set(self.optimizers) - set(state)
        if missing:
            raise ValueError(f"checkpoint lacks optimizer state for {sorted(missing)}")
        for k, opt in self.optimizers.items():
            opt.load_state_dict(state[k])
