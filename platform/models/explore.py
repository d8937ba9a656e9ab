"""Directed exploration: an ensemble's disagreement as an intrinsic reward in imagination.

Not in the DayDreaming paper; an opt-in (``BehaviorConfig.intrinsic_scale > 0``) for the failure that
studies/learning measured on Reach: runs whose policy settles a few centimetres from the goal never collect
frames near it, so the reward head and the critic stay flat (or fall) exactly where the return is made.

K small MLPs, initialised differently and trained on the same posterior states s_t = (h_t, z_t), each predict a
target from s_t. Where the replay holds many states they agree; where it holds none they disagree. The intrinsic
reward of a state is the ensemble's standard deviation, averaged over the target's dimensions
(:meth:`Disagreement.intrinsic_reward`), added times ``intrinsic_scale`` to the imagined reward of eq. (4). Two
targets (``BehaviorConfig.disagreement_target``, built by :func:`ensemble_targets`):

- ``"stoch"``: Plan2Explore (Sekar et al. 2020, "Planning to Explore via Self-Supervised World Models";
  DreamerV2's ``expl.py``): the next stochastic state z_{t+1}. The spread is divided by a running mean of itself
  (DreamerV2's ``StreamNorm``), so the bonus is relative novelty, the same everywhere the replay does not reach.
- ``"reward"``: the reward r_t of eq. (4)'s target, i.e. an ensemble of reward heads. The spread is kept in
  reward units, so reward + scale * spread is an upper confidence bound on the reward (optimism under
  uncertainty): the bonus is largest where the reward itself is unknown, not wherever the latent is novel.

A third bonus needs no training (:class:`LatentCounts`, ``BehaviorConfig.count_scale``): visit counts of the
posterior states in hashed cells of the latent space (as Tang et al. 2017, "#Exploration: A Study of Count-Based
Exploration for Deep Reinforcement Learning", count hashed states), scale / sqrt(1 + n). A count does not
generalise the way a fitted ensemble does: a cell the replay has not filled keeps its full bonus however smooth
the nets around it are.

Shapes are batch-major like the rest of simreal.models: features (..., F), predictions (K, ..., O).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .nets import check_shape, elu
from .rssm import RSSMState


def ensemble_targets(post: RSSMState, reward: torch.Tensor, is_first: torch.Tensor, target: str,
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inputs (B, T', F), targets (B, T', O) and a keep mask (B, T') for the ensemble, from posterior sequences.

    ``"stoch"``: s_t -> z_{t+1} for t < T - 1, skipped where ``is_first[:, t + 1]`` (across an episode boundary
    nothing is predictable). ``"reward"``: s_t -> r_t, skipped where ``is_first[:, t]`` (the first frame of an
    episode carries no reward). Everything is detached: gradients reach only the ensemble.
    """
    B, T = is_first.shape
    check_shape(f"ensemble posterior deter (B, T = {B}, {T})", post.deter, (B, T, None))
    features = post.features().detach()
    if target == "stoch":
        return features[:, :-1], post.stoch.detach()[:, 1:], ~is_first[:, 1:]
    if target == "reward":
        check_shape(f"ensemble reward (B, T = {B}, {T})", reward, (B, T))
        return features, reward.detach().to(features.dtype)[..., None], ~is_first
    raise ValueError(f"ensemble target must be 'stoch' or 'reward', got {target!r}")


class Disagreement(nn.Module):
    """An ensemble of ``models`` one-hidden-layer MLPs s_t -> target, evaluated as one matmul and one bmm.

    ``normalise``: :meth:`intrinsic_reward` divides the spread by its running mean (Plan2Explore); otherwise the
    spread stays in the target's units and the running mean is only tracked, for the ``explore/disagreement`` metric.
    """

    def __init__(self, feature_dim: int, target_dim: int, models: int, units: int, norm_momentum: float = 0.99,
                 normalise: bool = True):
        super().__init__()
        if models < 2:
            raise ValueError(f"Disagreement needs at least 2 models for a spread, got {models=}")
        self.feature_dim, self.target_dim, self.models, self.units = feature_dim, target_dim, models, units
        self.norm_momentum, self.normalise = norm_momentum, normalise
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

    def loss(self, features: torch.Tensor, target: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """Mean squared error of every member's prediction, summed over members, on the kept (B, T') positions of
        :func:`ensemble_targets`' features (B, T', F) and targets (B, T', O)."""
        check_shape(f"disagreement target (B, T', O = {self.target_dim})", target, (*features.shape[:-1], self.target_dim))
        keep = keep.to(features.dtype)
        error = (self(features) - target).square().mean(-1)  # (K, B, T')
        return (error * keep).sum() / keep.sum().clamp(min=1.0)  # sum over members of each one's mean

    def intrinsic_reward(self, features: torch.Tensor, update_norm: bool = False, grad: bool = False) -> torch.Tensor:
        """Disagreement (...,) of features (..., F): ensemble std, averaged over the target's dimensions, divided
        by its running mean if ``normalise`` (the mean is updated with this batch's mean when ``update_norm``).

        ``grad=False``: no gradient; with ``actor_grad='dynamics'`` the actor then sees the bonus only through the
        critic, which learns the bonus-inclusive lambda-returns. ``grad=True`` (``BehaviorConfig.intrinsic_grad``):
        differentiable with respect to ``features``, so that the actor also climbs the spread through the imagined
        dynamics, as it climbs eq. (4)'s reward (the running mean stays a constant).
        """
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
            pred = self(features)  # (K, ..., O)
            # The spread by hand: torch's std over the leading (member) dim was ~15x slower than these passes. The
            # variance is kept off 0, where sqrt's gradient is infinite (grad=True).
            raw = (pred - pred.mean(0)).square().mean(0).clamp_min(1e-12).sqrt().mean(-1)  # (...,) population std
        if update_norm:
            batch_mean = raw.detach().mean()
            if float(self.reward_mean) == 0.0:
                self.reward_mean.copy_(batch_mean)
            else:
                self.reward_mean.lerp_(batch_mean, 1.0 - self.norm_momentum)
        return raw / self.reward_mean if self.normalise and float(self.reward_mean) > 0.0 else raw


class LatentCounts(nn.Module):
    """Decayed visit counts of latent states in hashed grid cells, and the count bonus 1 / sqrt(1 + n).

    A state's cell is a grid cell of ``dims`` fixed Gaussian projections of its features s_t = (h_t, z_t), each
    centred and scaled by a running mean and std of the counted states' projections and cut into bins ``width``
    stds wide (the p-stable locality-sensitive hash of Datar et al. 2004, which keeps Euclidean neighbours
    together: states far from every counted one fall in cells never counted, whatever their direction, unlike
    SimHash's sign cones). The bin vector is hashed into a table of ``2**bits`` counts. With ``tables`` > 1 there
    are that many such tables, each with its own ``dims`` projections (an LSH ensemble), and the bonus is the mean
    of their bonuses: whether a state's cell stands out then no longer hangs on one projection draw (one table's
    goal-to-shell contrast moved 0.6-3x between draws on trained models; studies/learning, runs 66-67), the
    draw's variance falling as 1 / ``tables``. :meth:`update` counts one
    batch of posterior states, after multiplying every count by ``decay``: the features move as the world model
    trains, so old counts fade (with ``decay`` = 0.99 a count's half-life is 69 updates) and the table tracks the
    replay's density under the current representation. The bonus (:meth:`intrinsic_reward`) has no gradient:
    with ``actor_grad='dynamics'`` the actor sees it through the critic, which learns the bonus-inclusive
    lambda-returns.

    Computed in float32 whatever the autocast: a bf16 projection would move states across bin boundaries.
    """

    def __init__(self, feature_dim: int, bits: int, decay: float, dims: int = 6, width: float = 1.0,
                 stat_momentum: float = 0.99, tables: int = 1):
        super().__init__()
        if not 1 <= bits <= 24:
            raise ValueError(f"LatentCounts bits must be in [1, 24] (a table of 2**bits cells), got {bits=}")
        if not 0.0 < decay <= 1.0:
            raise ValueError(f"LatentCounts decay must be in (0, 1], got {decay=}")
        if dims < 1 or not width > 0.0:
            raise ValueError(f"LatentCounts needs dims >= 1 and width > 0, got {dims=}, {width=}")
        if tables < 1:
            raise ValueError(f"LatentCounts needs tables >= 1, got {tables=}")
        self.feature_dim, self.bits, self.decay, self.dims = feature_dim, bits, decay, dims
        self.width, self.stat_momentum, self.tables = width, stat_momentum, tables
        # Table k's projections are columns k*dims .. (k+1)*dims - 1 and its counts entries k*2**bits ..
        # (k+1)*2**bits - 1, so tables never collide. Each table draws its projection, then its multipliers, in
        # turn: an ensemble's first table is the one table the same seed draws alone.
        # Odd multipliers below 2**20 and bins clamped to +-2**10: the hash's products and sum stay far below 2**63.
        draws = [(torch.randn(feature_dim, dims), torch.randint(0, 2 ** 19, (dims,), dtype=torch.int64) * 2 + 1)
                 for _ in range(tables)]
        self.register_buffer("projection", torch.cat([projection for projection, _ in draws], dim=1))
        self.register_buffer("multipliers", torch.cat([multipliers for _, multipliers in draws]))
        self.register_buffer("counts", torch.zeros(tables * 2 ** bits))
        self.register_buffer("offsets", torch.arange(tables, dtype=torch.int64) * 2 ** bits, persistent=False)
        self.register_buffer("proj_mean", torch.zeros(tables * dims))
        self.register_buffer("proj_sq_mean", torch.ones(tables * dims))
        self.register_buffer("updates", torch.zeros((), dtype=torch.int64))

    def project(self, features: torch.Tensor) -> torch.Tensor:
        """The projections (..., tables * dims) of ``features`` (..., F), in float32."""
        check_shape(f"count features (..., F = {self.feature_dim})", features,
                    (*[None] * (features.dim() - 1), self.feature_dim))
        with torch.autocast(features.device.type, enabled=False):
            return features.float() @ self.projection

    def bins(self, features: torch.Tensor) -> torch.Tensor:
        """The grid cell (..., tables * dims) int64 of each state: floor((projection - mean) / (width * std))."""
        std = (self.proj_sq_mean - self.proj_mean.square()).clamp_min(1e-12).sqrt()
        scaled = (self.project(features) - self.proj_mean) / (self.width * std)
        return scaled.floor().clamp(-2 ** 10, 2 ** 10).long()

    def cells(self, features: torch.Tensor) -> torch.Tensor:
        """The index (..., tables) int64 into :attr:`counts` of each state of ``features`` (..., F) in each table:
        table k's cell of the state, in [k * 2**bits, (k + 1) * 2**bits)."""
        products = (self.bins(features) * self.multipliers).unflatten(-1, (self.tables, self.dims))
        return torch.remainder(products.sum(-1), 2 ** self.bits) + self.offsets

    @torch.no_grad()
    def update(self, features: torch.Tensor) -> None:
        """Move the projections' running mean and std to this batch, decay every count, then count each state of
        ``features`` (..., F) in its cell."""
        x = features.detach().reshape(-1, self.feature_dim)
        p = self.project(x)
        # The first batch sets the statistics (weight 1), later ones move them by 1 - momentum; the weight is a
        # tensor so that the update reads no device value back to the host (a GPU sync every update).
        weight = (1.0 - self.stat_momentum) + self.stat_momentum * (self.updates == 0).float()
        self.proj_mean.lerp_(p.mean(0), weight)
        self.proj_sq_mean.lerp_(p.square().mean(0), weight)
        self.counts.mul_(self.decay)
        self.counts.index_add_(0, self.cells(x).flatten(), torch.ones(x.shape[0] * self.tables, device=x.device))
        self.updates += 1

    def intrinsic_reward(self, features: torch.Tensor) -> torch.Tensor:
        """Count bonus (...,) of ``features`` (..., F): the mean over the tables of 1 / sqrt(1 + n(cell)), 1 where
        no table has counted the state's cell."""
        with torch.no_grad():
            return (1.0 + self.counts[self.cells(features)]).rsqrt().mean(-1)

    def occupied_cells(self) -> torch.Tensor:
        """How many cells hold a count of at least 1, summed over the tables (a metric: the replay's spread)."""
        return (self.counts >= 1.0).sum()
