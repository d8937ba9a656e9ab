"""World models: DayDreaming (contrastive, no decoder) and the DreamerV2 baseline (image decoder).

Both share the encoder, the RSSM of eq. (1) and the reward head of eq. (4);
they differ in the representation term of the ELBO, eq. (6):

* ``representation="contrastive"`` (DayDreaming = DreamingV2): eq. (3), InfoNCE
  between the online encoder / model state and a momentum (EMA) encoder that
  sees a differently random-cropped view;
* ``representation="reconstruction"`` (DreamerV2): log p(o_t | s_t) of a
  transposed-conv decoder, unit-variance Gaussian per pixel.
"""

from __future__ import annotations

import copy
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from . import losses
from .config import WorldModelConfig
from .nets import ConvDecoder, ConvEncoder, FloatLinear, check_shape, full_precision, mlp, preprocess_images, random_crop
from .rssm import RSSM, RSSMState

Representation = Literal["contrastive", "reconstruction"]


class WorldModel(nn.Module):
    """Encoder + RSSM + reward (and continue) heads + contrastive or reconstruction term."""

    def __init__(self, cfg: WorldModelConfig, action_dim: int, representation: Representation,
                 image_hw: tuple[int, int] = (64, 64)):
        super().__init__()
        self.cfg, self.action_dim, self.representation = cfg, action_dim, representation
        self.image_hw = tuple(image_hw)
        self.encoder = ConvEncoder(cfg.cnn_depth, image_hw)
        self.rssm = RSSM(action_dim, self.encoder.out_dim, cfg.deter_dim, cfg.hidden_dim, cfg.stoch_groups,
                         cfg.stoch_classes, cfg.unimix)
        feat = self.rssm.feature_dim
        twohot = cfg.reward_dist == "twohot"
        self.reward_head = mlp(feat, cfg.reward_bins if twohot else 1, cfg.mlp_units, cfg.mlp_layers)  # eq. (4)
        # The two-hot bins are rebuilt from the config, not stored: checkpoints keep the state dict they had.
        self.register_buffer("reward_bin_values", torch.linspace(cfg.reward_bins_low, cfg.reward_bins_high,
                                                                 cfg.reward_bins) if twohot else torch.zeros(0),
                             persistent=False)
        if twohot:  # a uniform softmax at the start, as DreamerV3 zero-initialises its reward head's output
            nn.init.zeros_(self.reward_head[-1].weight)
            nn.init.zeros_(self.reward_head[-1].bias)
        self.continue_head = mlp(feat, 1, cfg.mlp_units, cfg.mlp_layers) if cfg.predict_continue else None
        if representation == "contrastive":
            # FCN1^1 on the online embedding, FCN for the model state, bilinear W for each term of eq. (3).
            self.embed_proj = FloatLinear(self.encoder.out_dim, cfg.contrast_dim)
            self.latent_proj = FloatLinear(feat, cfg.contrast_dim)
            self.w_embed = nn.Parameter(torch.eye(cfg.contrast_dim) + 0.01 * torch.randn(cfg.contrast_dim, cfg.contrast_dim))
            self.w_latent = nn.Parameter(torch.eye(cfg.contrast_dim) + 0.01 * torch.randn(cfg.contrast_dim, cfg.contrast_dim))
            # Enc^2, FCN1^2: EMA copies, never trained by gradients.
            self.momentum_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
            self.momentum_proj = copy.deepcopy(self.embed_proj).requires_grad_(False)
            self.decoder = None
        elif representation == "reconstruction":
            self.decoder = ConvDecoder(feat, cfg.cnn_depth, image_hw)
        else:
            raise ValueError(f"representation must be 'contrastive' or 'reconstruction', got {representation=}")

    # ------------------------------------------------------------------------------------------------------------
    def parts(self) -> dict[str, list[nn.Module]]:
        """Named trainable parts, for freezing: encoder, rssm, reward, continue, contrast / decoder."""
        out: dict[str, list[nn.Module]] = {"encoder": [self.encoder], "rssm": [self.rssm], "reward": [self.reward_head]}
        if self.continue_head is not None:
            out["continue"] = [self.continue_head]
        if self.representation == "contrastive":
            out["contrast"] = [self.embed_proj, self.latent_proj]
        else:
            out["decoder"] = [self.decoder]
        return out

    def momentum_modules(self) -> list[tuple[nn.Module, nn.Module]]:
        """(online, momentum) pairs updated by EMA."""
        if self.representation != "contrastive":
            return []
        return [(self.encoder, self.momentum_encoder), (self.embed_proj, self.momentum_proj)]

    def trainable_parameters(self) -> list[nn.Parameter]:
        momentum = {id(p) for _, m in self.momentum_modules() for p in m.parameters()}
        return [p for p in self.parameters() if p.requires_grad and id(p) not in momentum]

    @torch.no_grad()
    def update_momentum(self) -> None:
        """theta_m <- (1 - tau) theta_m + tau theta (MoCo/CURL momentum encoder)."""
        tau = self.cfg.momentum_tau
        for online, momentum in self.momentum_modules():
            for p_online, p_momentum in zip(online.parameters(), momentum.parameters()):
                p_momentum.lerp_(p_online, tau)

    # ------------------------------------------------------------------------------------------------------------
    def embed(self, images_u8: torch.Tensor) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> (N, E) with the online encoder, no augmentation (acting)."""
        return self.encoder(preprocess_images(images_u8))

    def heads(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Reward mean (eq. (4)) and continue logit for features (..., F) -> (...), (...)."""
        return self._reward_mean(self.reward_head(features)), self._continue_logit(features)

    def _reward_mean(self, head_out: torch.Tensor) -> torch.Tensor:
        """The reward head's output (..., 1) or its two-hot logits (..., K) -> the reward mean (...)."""
        if self.cfg.reward_dist == "twohot":
            return losses.twohot_mean(head_out, self.reward_bin_values)
        return head_out.squeeze(-1)

    def _continue_logit(self, features: torch.Tensor) -> torch.Tensor | None:
        return self.continue_head(features).squeeze(-1) if self.continue_head is not None else None

    def views(self, images_u8: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The float encoder inputs of a batch's images (B, T, H, W, 3) uint8: ``(online view, momentum view)``.

        Contrastive: two random crops (the online one only with ``augment_online``), each (B*T, 3, H, W);
        reconstruction: the uncropped images and None. Kept out of :meth:`loss_from_views` because the
        per-image crop is a Python loop that ``torch.compile`` cannot trace.
        """
        B, T = images_u8.shape[:2]
        check_shape(f"world model image (B, T = {B}, {T})", images_u8, (B, T, *self.image_hw, 3))
        flat_u8 = images_u8.flatten(0, 1)  # (B*T, H, W, 3)
        if self.representation != "contrastive":
            return preprocess_images(flat_u8), None
        if self.cfg.augment_online:
            view_online, view_momentum = map(preprocess_images, random_crop(flat_u8, self.cfg.crop_pad_px, views=2))
        else:
            view_online = preprocess_images(flat_u8)
            view_momentum = preprocess_images(random_crop(flat_u8, self.cfg.crop_pad_px))
        return view_online, view_momentum

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, RSSMState, dict[str, torch.Tensor]]:
        """Negative ELBO, eq. (6), on a batch of sequences: :meth:`views` then :meth:`loss_from_views`.

        batch: image uint8 (B, T, H, W, 3), action (B, T, A), reward (B, T),
        is_first (B, T) bool, is_terminal (B, T) bool. Returns the loss, the
        posterior states (B, T, ...) and detached metrics (``wm/...`` keys).
        """
        return self.loss_from_views(batch, *self.views(batch["image"]))

    def loss_from_views(self, batch: dict[str, torch.Tensor], view_online: torch.Tensor,
                        view_momentum: torch.Tensor | None,
                        ) -> tuple[torch.Tensor, RSSMState, dict[str, torch.Tensor]]:
        """:meth:`loss` given the batch's encoder inputs from :meth:`views` (the part ``--compile`` compiles)."""
        images = batch["image"]
        B, T = images.shape[:2]
        check_shape(f"world model action (B, T = {B}, {T})", batch["action"], (B, T, self.action_dim))
        check_shape(f"world model reward (B, T = {B}, {T})", batch["reward"], (B, T))
        check_shape(f"world model online view (B*T = {B * T})", view_online, (B * T, 3, *self.image_hw))
        metrics: dict[str, torch.Tensor] = {}
        embed_flat = self.encoder(view_online)  # (B*T, E), encoder batched over B*T
        embed = embed_flat.unflatten(0, (B, T))
        post, post_logits, prior_logits = self.rssm.observe(embed, batch["action"], batch["is_first"])
        features = post.features()  # (B, T, F)
        kl_term, kl_value = losses.kl_loss(post_logits, prior_logits, self.cfg.kl_balance, self.cfg.kl_free_nats)
        reward_out = self.reward_head(features)  # (B, T, 1) or (B, T, K)
        reward_mean, cont_logit = self._reward_mean(reward_out), self._continue_logit(features)
        if self.cfg.reward_dist == "twohot":
            reward_logp = losses.reward_log_prob_twohot(reward_out, batch["reward"], self.reward_bin_values)
        else:
            reward_logp = losses.reward_log_prob(reward_mean, batch["reward"])
        cont_logp = None
        if cont_logit is not None:
            cont_target = (~batch["is_terminal"]).to(cont_logit.dtype)
            cont_logp = -F.binary_cross_entropy_with_logits(cont_logit, cont_target, reduction="none")
            metrics["wm/continue_nll"] = -cont_logp.mean().detach()
        if self.representation == "contrastive":
            with torch.no_grad():
                key = self.momentum_proj(self.momentum_encoder(view_momentum))  # (B*T, Dc)
            group_ids = None
            if self.cfg.contrast_negatives == "sequence":
                group_ids = torch.arange(B, device=embed_flat.device).repeat_interleave(T)
            query_embed, query_latent = self.embed_proj(embed_flat), self.latent_proj(features.flatten(0, 1))
            with full_precision(key.device.type):  # the (B*T)^2 similarities in float32 under bf16 autocast
                rep_loss, rep_metrics = losses.contrastive_loss(query_embed, query_latent, key, self.w_embed,
                                                                self.w_latent, group_ids)
            metrics.update({f"wm/{k}": v for k, v in rep_metrics.items()})
            metrics["wm/contrast_loss"] = rep_loss.detach()
        else:
            recon = self.decoder(features.flatten(0, 1))  # (B*T, 3, H, W)
            target = view_online  # the uncropped images, preprocessed
            image_nll = -losses.gaussian_log_prob(recon, target).sum((1, 2, 3)).mean()
            rep_loss = self.cfg.image_loss_scale * image_nll
            metrics["wm/image_nll"] = image_nll.detach()
        reward_logp_loss = reward_logp
        if self.cfg.reward_high_weight != 1.0:
            reward_logp_loss = reward_logp * losses.reward_frame_weights(
                batch["reward"], self.cfg.reward_high_threshold, self.cfg.reward_high_weight)
        loss = losses.elbo_loss(kl_term, rep_loss, reward_logp_loss, self.cfg.kl_scale, cont_logp,
                                self.cfg.reward_loss_scale)
        metrics["wm/kl"] = kl_value
        metrics["wm/reward_nll"] = -reward_logp.mean().detach()
        metrics["wm/reward_mse"] = ((reward_mean - batch["reward"]) ** 2).mean().detach()
        metrics["wm/loss"] = loss.detach()
        metrics["wm/prior_entropy"] = -(prior_logits.softmax(-1) * prior_logits.log_softmax(-1)).sum((-2, -1)).mean().detach()
        return loss, post, metrics
