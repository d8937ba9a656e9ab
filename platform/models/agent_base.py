"""What every agent offers the training loop: acting with recurrent state, updates, parts, optimizer state."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from simreal.constants import OBS_IMAGE


def resolve_device(name: str, field: str = "device") -> torch.device:
    """``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (CUDA where torch sees a GPU, else the CPU) -> a device.

    Raises a one-line ``ValueError`` naming ``field`` for another name or a CUDA device this torch cannot use.
    """
    text = str(name).strip().lower()
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(text)
    except RuntimeError:
        device = None
    if device is None or device.type not in ("cpu", "cuda"):
        raise ValueError(f"{field} must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {name!r}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{field}={name!r}, but this torch ({torch.__version__}) sees no CUDA GPU; "
                             f"use 'cpu' (or 'auto')")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"{field}={name!r}, but torch sees {torch.cuda.device_count()} CUDA GPU(s)")
        return device
    return torch.device("cpu")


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

    @property
    def device(self) -> torch.device:
        """Where the agent's weights live (``agent.to(device)`` moves them); batches and observations go there."""
        return self.update_count.device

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
            noise: torch.Tensor | None = None) -> tuple[torch.Tensor, Any]:
        """obs[image]: uint8 (B, H, W, 3); is_first (B,) bool. Returns action (B, A) in [-1, 1] and the new state.

        ``noise`` (B, A), with ``explore``: the standard-normal part of the exploration sample, mean + std * noise
        (models/action_noise.py's correlated draws); None draws it white, fresh. Ignored without ``explore``.
        """
        raise NotImplementedError

    @torch.no_grad()
    def act_numpy(self, obs: dict[str, np.ndarray], is_first: bool, state: Any, explore: bool,
                  noise: torch.Tensor | None = None) -> tuple[np.ndarray, Any]:
        """Single unbatched env observation -> action (A,) float32 (on the CPU), new state (on the agent's device).

        ``noise``: (A,), as :meth:`act`'s."""
        image = torch.from_numpy(np.ascontiguousarray(obs[OBS_IMAGE]))[None].to(self.device)
        first = torch.tensor([is_first], device=self.device)
        if noise is not None:
            noise = noise.to(self.device)[None]
        action, state = self.act({OBS_IMAGE: image}, first, state, explore, noise)
        return action[0].cpu().numpy().astype(np.float32), state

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
