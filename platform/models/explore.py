"""Directed exploration: Plan2Explore's ensemble disagreement as an intrinsic reward in imagination.

Not in the DayDreaming paper; an opt-in (``BehaviorConfig.intrinsic_scale > 0``) for the failure that
studies/learning measured on Reach: runs whose policy settles a few centimetres from the goal never collect
frames near it, so the reward head and the critic stay flat exactly where the return is made.

Following Sekar et al. 2020 ("Planning to Explore via Self-Supervised World Models") and DreamerV2's
``expl.py``: K small MLPs, initialised differently and trained on the same posterior states, each predict the
next step's stochastic state z_{t+1} from s_t = (h_t, z_t). Where the replay holds many transitions they agree;
where it holds none they disagree. The intrinsic reward of a state is the ensemble's standard deviation, averaged
over the target's dimensions (:meth:`Disagreement.intrinsic_reward`); divided by a running mean of itself
(DreamerV2's ``StreamNorm``) it is added, times ``intrinsic_scale``, to the imagined reward of eq. (4).

Shapes are batch-major like the rest of simreal.models: features (..., F), predictions (K, ..., G*C).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .nets import check_shape, elu
from .rssm import RSSMState


class Disagreement(nn.Module):
    """An ensemble of ``models`` one-hidden-layer MLPs s_t -> z_{t+1}, evaluated as one matmul and one bmm."""

    def __init__(self, feature_dim: int, target_dim: int, models: int, units: int, norm_momentum: float = 0.99):
        super().__init__()
        if models < 2:
            raise ValueError(f"Disagreement needs at least 2 models for a spread, got {models=}")
        self.feature_dim, self.target_dim, self.models, self.units = feature_dim, target_dim, models, units
        self.norm_momentum = norm_momentum
        # Layer 1 of every member side by side: (F, K*U); layer 2 block-diagonal as (K, U, O). Each member gets
        # nn.Linear's default (Kaiming-uniform) initialisation with its own draws.
        w1 = torch.empty(models * units, feature_dim)
        b1 = torch.empty(models * units)
        w2 = torch.empty(models, units, target_dim)
        b2 = torch.empty(models, 1, target_dim)
        for k in range(models):
            first, second = nn.Linear(feature_dim, units), nn.Linear(units, target_dim)
            w1[k * units:(k + 1) * units], b1[k * units:(k + 1) * units] = first.weight.data, first.bias.data
            w2[k], b2[k, 0] = second.weight.data.T, second.bias.data
        self.w1, self.b1 = nn.Parameter(w1), nn.Parameter(b1)
        self.w2, self.b2 = nn.Parameter(w2), nn.Parameter(b2)
        # Running mean of the raw intrinsic reward, for the normalisation; 0 until the first update_norm.
        self.register_buffer("reward_mean", torch.zeros(()))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Predictions of every member: features (..., F) -> (K, ..., O)."""
        lead = features.shape[:-1]
        check_shape(f"disagreement features (..., F = {self.feature_dim})", features, (*[None] * len(lead), self.feature_dim))
        x = features.reshape(-1, self.feature_dim)  # (N, F)
        hidden = elu(F.linear(x, self.w1, self.b1))  # (N, K*U)
        hidden = hidden.unflatten(-1, (self.models, self.units)).transpose(0, 1)  # (K, N, U)
        out = torch.baddbmm(self.b2, hidden, self.w2)  # (K, N, O)
        return out.unflatten(1, lead) if lead else out[:, 0]

    def loss(self, post: RSSMState, is_first: torch.Tensor) -> torch.Tensor:
        """Mean squared error of every member's z_{t+1} prediction on posterior sequences (B, T, ...).

        The pair (t, t + 1) is skipped where ``is_first[:, t + 1]``: across an episode boundary nothing is
        predictable. Gradients reach only the ensemble (the posterior is detached).
        """
        B, T = is_first.shape
        check_shape(f"disagreement posterior deter (B, T = {B}, {T})", post.deter, (B, T, None))
        features = post.features().detach()[:, :-1]  # (B, T-1, F)
        target = post.stoch.detach()[:, 1:]  # (B, T-1, O)
        keep = (~is_first[:, 1:]).to(features.dtype)  # (B, T-1)
        error = (self(features) - target).square().mean(-1)  # (K, B, T-1)
        return (error * keep).sum() / keep.sum().clamp(min=1.0)  # sum over members of each one's mean

    @torch.no_grad()
    def intrinsic_reward(self, features: torch.Tensor, update_norm: bool = False) -> torch.Tensor:
        """Normalised disagreement (...,) of features (..., F): ensemble std, averaged over the target's
        dimensions, divided by its running mean (updated with this batch's mean when ``update_norm``).

        No gradient: with ``actor_grad='dynamics'`` the actor sees the bonus through the critic, which learns
        the bonus-inclusive lambda-returns (differentiating the ensemble too would add its backward, about
        5 GFLOP, to the cpu preset's ~37 GFLOP update; not measured).
        """
        pred = self(features)  # (K, ..., O)
        # The spread by hand: torch's std over the leading (member) dim was ~15x slower than these three passes.
        raw = (pred - pred.mean(0)).square_().mean(0).sqrt_().mean(-1)  # (...,) population std, mean over O
        if update_norm:
            batch_mean = raw.mean()
            if float(self.reward_mean) == 0.0:
                self.reward_mean.copy_(batch_mean)
            else:
                self.reward_mean.lerp_(batch_mean, 1.0 - self.norm_momentum)
        return raw / self.reward_mean if float(self.reward_mean) > 0.0 else raw
