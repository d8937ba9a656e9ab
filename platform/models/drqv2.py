"""DrQ-v2 baseline (Yarats et al. 2021): model free, random-shift augmentation, n-step DDPG, scheduled noise.

Differences from the reference implementation, all deliberate: single frames
instead of a 3-frame stack (the tasks' state is visible in one frame, velocity
is commanded); updates follow this platform's protocol (N updates after each
episode) rather than one update per env step; the uniform-random warm-up is
the loop's prefill.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from simreal.constants import OBS_IMAGE

from .agent_base import Agent, _clip_and_step
from .config import DrQConfig
from .nets import check_shape, preprocess_images, random_crop

_GRAD_CLIP_NORM = 1e6  # DrQ-v2 does not clip; a huge bound keeps the norm metric.


class DrQEncoder(nn.Module):
    """4 convs 3x3 (the first with stride 2), ReLU; output size found by a dummy forward."""

    def __init__(self, channels: int, image_hw: tuple[int, int]):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, channels, 3, stride=2), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, stride=1), nn.ReLU(),
        )
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, 3, *image_hw)).numel())
        self.to(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images).flatten(1)


def _trunk(in_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


class DrQActor(nn.Module):
    """Deterministic policy mean tanh(mu(trunk(e))); exploration std comes from the schedule."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int):
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.policy = nn.Sequential(nn.Linear(feature_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, hidden_dim),
                                    nn.ReLU(), nn.Linear(hidden_dim, action_dim))

    def forward(self, encoded: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.policy(self.trunk(encoded)))


class DrQCritic(nn.Module):
    """Twin Q networks on (trunk(e), a)."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int):
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)

        def q() -> nn.Sequential:
            return nn.Sequential(nn.Linear(feature_dim + action_dim, hidden_dim), nn.ReLU(),
                                 nn.Linear(hidden_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1))

        self.q1, self.q2 = q(), q()

    def forward(self, encoded: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.trunk(encoded), action], -1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class DrQV2Agent(Agent):
    """DrQ-v2: DDPG with n-step targets, twin clipped critics and random-shift augmentation."""

    name = "drqv2"

    def __init__(self, cfg: DrQConfig, action_dim: int, image_hw: tuple[int, int] = (64, 64)):
        super().__init__()
        self.cfg, self.action_dim, self.image_hw = cfg, action_dim, tuple(image_hw)
        self.encoder = DrQEncoder(cfg.cnn_channels, image_hw)
        self.actor = DrQActor(self.encoder.out_dim, action_dim, cfg.feature_dim, cfg.hidden_dim)
        self.critic = DrQCritic(self.encoder.out_dim, action_dim, cfg.feature_dim, cfg.hidden_dim)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.register_buffer("env_steps", torch.zeros((), dtype=torch.long))
        self._build_optimizers()

    def parts(self) -> dict[str, list[nn.Module]]:
        return {"encoder": [self.encoder], "actor": [self.actor], "critic": [self.critic]}

    def _build_optimizers(self) -> None:
        self.optimizers = {}
        self._params = {}
        for key, module in (("encoder", self.encoder), ("actor", self.actor), ("critic", self.critic)):
            params = [p for p in module.parameters() if p.requires_grad]
            self._params[key] = params
            if params:
                self.optimizers[key] = torch.optim.Adam(params, lr=self.cfg.lr)

    def exploration_std(self) -> float:
        """Linear schedule from std_init to std_final over std_decay_steps env steps."""
        frac = min(1.0, float(self.env_steps) / self.cfg.std_decay_steps)
        return self.cfg.std_init + frac * (self.cfg.std_final - self.cfg.std_init)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], is_first: torch.Tensor, state: None, explore: bool,
            noise: torch.Tensor | None = None) -> tuple[torch.Tensor, None]:
        mean = self.actor(self.encoder(preprocess_images(obs[OBS_IMAGE])))
        if not explore:
            return mean, None
        self.env_steps += mean.shape[0]
        if noise is None:
            noise = torch.randn_like(mean)
        else:
            check_shape("act noise (B, A)", noise, tuple(mean.shape))
        return (mean + self.exploration_std() * noise).clamp(-1.0, 1.0), None

    def _policy_sample(self, encoded: torch.Tensor, std: float) -> torch.Tensor:
        mean = self.actor(encoded)
        noise = (std * torch.randn_like(mean)).clamp(-self.cfg.std_clip, self.cfg.std_clip)
        return (mean + noise).clamp(-1.0, 1.0)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One DrQ-v2 update on n-step transitions.

        batch: image, next_image uint8 (B, H, W, 3); action (B, A); reward (B,) the
        discounted n-step reward sum; discount (B,) gamma^m (0 after a termination).
        """
        cfg = self.cfg
        B = batch["image"].shape[0]
        check_shape(f"drqv2 image (B = {B})", batch["image"], (B, *self.image_hw, 3))
        check_shape(f"drqv2 action (B = {B})", batch["action"], (B, self.action_dim))
        check_shape(f"drqv2 reward (B = {B})", batch["reward"], (B,))
        std = self.exploration_std()
        both = torch.cat([batch["image"], batch["next_image"]], 0)
        augmented = preprocess_images(random_crop(both, cfg.crop_pad_px))
        metrics: dict[str, torch.Tensor] = {}
        encoded_obs = self.encoder(augmented[:B])
        with torch.no_grad():
            encoded_next = self.encoder(augmented[B:])
            next_action = self._policy_sample(encoded_next, std)
            q1_t, q2_t = self.critic_target(encoded_next, next_action)
            target_q = batch["reward"] + batch["discount"] * torch.minimum(q1_t, q2_t)
        if "critic" in self.optimizers:
            q1, q2 = self.critic(encoded_obs, batch["action"])
            c_loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
            for key in ("encoder", "critic"):
                if key in self.optimizers:
                    self.optimizers[key].zero_grad(set_to_none=True)
            c_loss.backward()
            metrics["critic/grad_norm"] = _clip_and_step(self.optimizers["critic"], self._params["critic"],
                                                         _GRAD_CLIP_NORM)
            if "encoder" in self.optimizers:
                _clip_and_step(self.optimizers["encoder"], self._params["encoder"], _GRAD_CLIP_NORM)
            metrics["critic/loss"] = c_loss.detach()
            metrics["critic/q"] = q1.mean().detach()
            metrics["critic/target_q"] = target_q.mean()
        if "actor" in self.optimizers:
            action = self._policy_sample(encoded_obs.detach(), std)
            q1_pi, q2_pi = self.critic(encoded_obs.detach(), action)
            a_loss = -torch.minimum(q1_pi, q2_pi).mean()
            opt = self.optimizers["actor"]
            opt.zero_grad(set_to_none=True)
            grads = torch.autograd.grad(a_loss, self._params["actor"])
            for p, g in zip(self._params["actor"], grads):
                p.grad = g
            metrics["actor/grad_norm"] = _clip_and_step(opt, self._params["actor"], _GRAD_CLIP_NORM)
            metrics["actor/loss"] = a_loss.detach()
        with torch.no_grad():
            for p, p_t in zip(self.critic.parameters(), self.critic_target.parameters()):
                p_t.lerp_(p, cfg.critic_tau)
        metrics["actor/std"] = torch.tensor(std, device=self.device)
        self.update_count += 1
        return metrics
