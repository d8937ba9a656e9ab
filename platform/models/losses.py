"""The DayDreaming objectives, one function per equation of the paper (section II).

Signs: the paper writes objectives to *maximise* (J). Every function here
returns a quantity to *minimise* (a loss), i.e. -J, unless its name says
``log_prob``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def categorical_kl(post_logits: torch.Tensor, prior_logits: torch.Tensor) -> torch.Tensor:
    """Eq. (2): KL[q(z_t | h_t, o_t) || p(z~_t | h_t)] for G independent categoricals.

    post_logits, prior_logits: (..., G, C). Returns (...): the KL summed over
    the G groups, sum_g sum_c q_gc (log q_gc - log p_gc), in nats.
    """
    log_q = post_logits.log_softmax(-1)
    log_p = prior_logits.log_softmax(-1)
    return (log_q.exp() * (log_q - log_p)).sum((-2, -1))


def kl_loss(post_logits: torch.Tensor, prior_logits: torch.Tensor, balance: float, free_nats: float,
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """The KL term of eq. (6) with DreamerV2's KL balancing and free nats.

    loss = alpha * max(mean KL[sg(q) || p], free) + (1 - alpha) * max(mean KL[q || sg(p)], free),
    alpha = ``balance``; both terms equal eq. (2) in value, they differ only in
    which side receives gradients (alpha = 0.5 is plain KL). The mean is over
    all (B, T) steps (DreamerV2's ``free_avg``). Returns ``(loss, mean KL value)``.
    """
    kl_prior_side = categorical_kl(post_logits.detach(), prior_logits).mean()
    kl_post_side = categorical_kl(post_logits, prior_logits.detach()).mean()
    free = torch.as_tensor(free_nats, dtype=kl_prior_side.dtype, device=kl_prior_side.device)
    loss = balance * torch.maximum(kl_prior_side, free) + (1.0 - balance) * torch.maximum(kl_post_side, free)
    return loss, kl_prior_side.detach()


def infonce_loss(query: torch.Tensor, key: torch.Tensor, weight: torch.Tensor,
                 group_ids: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """One term of eq. (3): InfoNCE with a bilinear similarity (CURL), as a loss (-J^CO term).

    query (N, Dq): online projections; key (N, Dk): momentum-encoder projections
    of the differently cropped view (no gradient is taken through ``key``);
    weight (Dq, Dk): the bilinear W. Sample i's positive is key i. Negatives are
    every other key, or only those with the same ``group_ids`` (N,) entry (the
    other time steps of the same sequence, eq. (3) read literally).

    loss_i = -log( exp(q_i W k_i) / sum_j exp(q_i W k_j) )

    Returns ``(mean loss, accuracy of picking the positive)``.
    """
    logits = query @ weight @ key.detach().T  # (N, N)
    if group_ids is not None:
        same = group_ids[:, None] == group_ids[None, :]
        logits = logits.masked_fill(~same, float("-inf"))
    logits = logits - logits.max(1, keepdim=True).values.detach()
    labels = torch.arange(query.shape[0], device=query.device)
    loss = F.cross_entropy(logits, labels)
    accuracy = (logits.argmax(1) == labels).float().mean()
    return loss, accuracy.detach()


def contrastive_loss(embed_proj: torch.Tensor, latent_proj: torch.Tensor, key_proj: torch.Tensor,
                     weight_embed: torch.Tensor, weight_latent: torch.Tensor,
                     group_ids: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Eq. (3): J^CO = InfoNCE(z^1, z^2) + InfoNCE(z_bar, z^2), as a loss.

    z^1 = ``embed_proj`` (Enc^1 -> FCN1^1 on view 1), z^2 = ``key_proj`` (the
    momentum pair Enc^2 -> FCN1^2 on view 2), z_bar = ``latent_proj`` (the
    projected model state s_t = (h_t, z_t)). All (N, .) with N = B*T.
    """
    loss_embed, acc_embed = infonce_loss(embed_proj, key_proj, weight_embed, group_ids)
    loss_latent, acc_latent = infonce_loss(latent_proj, key_proj, weight_latent, group_ids)
    return loss_embed + loss_latent, {"contrast_embed": loss_embed.detach(), "contrast_latent": loss_latent.detach(),
                                      "contrast_embed_acc": acc_embed, "contrast_latent_acc": acc_latent}


def gaussian_log_prob(mean: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """log N(target | mean, 1), elementwise."""
    return -0.5 * (target - mean) ** 2 - _HALF_LOG_2PI


def reward_log_prob(reward_mean: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
    """Eqs. (4)-(5): J^R = log p(r_t | z_t, h_t) with p a unit-variance Gaussian around the head's output.

    Choice: a Gaussian (DreamerV2 dmc ``reward_head.dist: mse``), not symlog
    two-hot; rewards here lie in [-0.1, 1], where MSE is well scaled. The opt-in
    ``world_model.reward_dist='twohot'`` uses :func:`reward_log_prob_twohot` instead.
    reward_mean, reward: (B, T). Returns (B, T).
    """
    return gaussian_log_prob(reward_mean, reward)


def twohot_encode(value: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """The two-hot encoding of ``value`` (...) on the increasing ``bins`` (K,): (..., K) weights summing to 1.

    The two bins around a value share its weight in proportion to its nearness, so ``encoding @ bins`` is the value
    itself inside [bins[0], bins[-1]]; values outside are clipped to the end bins (DreamerV3, Hafner et al. 2023).
    """
    K = bins.shape[0]
    v = value.clamp(bins[0], bins[-1])
    upper = torch.searchsorted(bins, v.contiguous(), right=False).clamp(1, K - 1)  # bins[upper-1] <= v <= bins[upper]
    lo, hi = bins[upper - 1], bins[upper]
    w_hi = (v - lo) / (hi - lo)
    out = torch.zeros(*v.shape, K, dtype=v.dtype, device=v.device)
    out.scatter_(-1, (upper - 1).unsqueeze(-1), (1.0 - w_hi).unsqueeze(-1))
    out.scatter_add_(-1, upper.unsqueeze(-1), w_hi.unsqueeze(-1))
    return out


def twohot_mean(logits: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """The mean of the categorical reward head, softmax(logits) @ bins: (..., K) -> (...)."""
    return (logits.float().softmax(-1) * bins).sum(-1)  # elementwise: a bf16 autocast leaves it float32


def reward_log_prob_twohot(logits: torch.Tensor, reward: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Eqs. (4)-(5) with a categorical p(r_t | z_t, h_t) over ``bins``: J^R = sum_k twohot(r_t)_k log softmax_k.

    The ``reward_dist='twohot'`` choice (WorldModelConfig; DreamerV3's reward head), in place of the Gaussian of
    :func:`reward_log_prob`. logits (B, T, K), reward (B, T), bins (K,). Returns (B, T).
    """
    target = twohot_encode(reward.float(), bins)
    return (target * logits.float().log_softmax(-1)).sum(-1)


def reward_frame_weights(reward: torch.Tensor, high_threshold: float, high_weight: float) -> torch.Tensor:
    """Per-frame weights of J^R in eq. (6): ``high_weight`` where r_t >= ``high_threshold``, 1 elsewhere.

    Not in the paper (whose eq. (6) weights every frame 1): the opt-in ``world_model.reward_high_weight``. Eq. (11)
    gives 1 inside the 7 mm radius and at most 0.8 outside, so a threshold of 0.9 picks the goal frames, rare in a
    replay, whose miss the Gaussian head otherwise prices at 0.026 nats. reward (B, T). Returns (B, T).
    """
    ones = torch.ones_like(reward)
    return torch.where(reward >= high_threshold, ones * high_weight, ones)


def elbo_loss(kl_term: torch.Tensor, representation_loss: torch.Tensor, reward_logp: torch.Tensor,
              kl_scale: float, continue_logp: torch.Tensor | None = None, reward_scale: float = 1.0) -> torch.Tensor:
    """Eq. (6): -J^ELBO = sum_i (beta * KL_i - J^CO_i - J^R_i), averaged over the (B, T) steps.

    ``reward_scale`` weights J^R (1 is eq. (6) as written).

    ``kl_term`` is the (balanced) KL loss of eq. (2); ``representation_loss`` is
    -J^CO of eq. (3) for DayDreaming, or the image negative log-likelihood for
    the DreamerV2 baseline; ``reward_logp`` (B, T) is eq. (5); the optional
    ``continue_logp`` (B, T) adds log p(c_t | s_t) of the continue head.
    """
    loss = kl_scale * kl_term + representation_loss - reward_scale * reward_logp.mean()
    if continue_logp is not None:
        loss = loss - continue_logp.mean()
    return loss


def lambda_return(reward: torch.Tensor, value: torch.Tensor, discount: torch.Tensor, lambda_: float) -> torch.Tensor:
    """Eq. (8): the lambda-return V_lambda(s_tau) over an imagined horizon, computed backwards.

    reward (H, N): r_{tau+1} for tau = 0..H-1 (predicted at s_{tau+1});
    value (H+1, N): v(s_tau) for tau = 0..H; discount (H, N): gamma * c_{tau+1}
    (c the predicted continue probability, 1 without a continue head).

    V_lambda(s_tau) = r_{tau+1} + discount_tau * ((1 - lambda) v(s_{tau+1}) + lambda V_lambda(s_{tau+1})),
    V_lambda(s_H) = v(s_H). This recursion equals eq. (8)'s weighted sum
    (1 - lambda) sum_n lambda^{n-1} V_N^n + lambda^{H-1} V_N^H of n-step returns.
    Returns (H, N): V_lambda(s_tau) for tau = 0..H-1.
    """
    H = reward.shape[0]
    if value.shape[0] != H + 1 or discount.shape[0] != H:
        raise ValueError(f"lambda_return: expected reward (H, N), value (H+1, N), discount (H, N); got "
                         f"{tuple(reward.shape)}, {tuple(value.shape)}, {tuple(discount.shape)}")
    # inputs_tau = r_{tau+1} + discount_tau * (1 - lambda) * v_{tau+1}
    inputs = reward + discount * (1.0 - lambda_) * value[1:]
    out = []
    last = value[-1]
    for tau in reversed(range(H)):
        last = inputs[tau] + discount[tau] * lambda_ * last
        out.append(last)
    return torch.stack(out[::-1], 0)


def critic_loss(value_pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Eq. (9): -J^VO = -sum_tau log q_v(V_lambda(s_tau) | s_tau), a unit-variance Gaussian critic.

    value_pred, target, weight: (H, N). ``target`` is V_lambda (no gradient);
    ``weight`` is the cumulative imagined discount (no gradient). Mean over N, sum over tau / H.
    """
    return -(weight.detach() * gaussian_log_prob(value_pred, target.detach())).mean()


def actor_loss(log_prob: torch.Tensor, entropy: torch.Tensor, target: torch.Tensor, baseline: torch.Tensor,
               weight: torch.Tensor, entropy_scale: float, mode: str) -> torch.Tensor:
    """Eq. (10): the actor objective J^AO, as a loss.

    ``mode='reinforce'`` is eq. (10): loss = -sum_tau log q_a(a_tau | s_tau) * sg(V_lambda(s_tau) - v(s_tau))
    (the paper's J^AO = sum log q * (v - V_lambda) is this loss); ``mode='dynamics'``
    backpropagates the lambda-return through the model instead: loss = -sum V_lambda.
    Both add an entropy bonus ``entropy_scale * H[q_a]``. All inputs (H, N);
    ``weight`` is the cumulative imagined discount (no gradient).
    """
    if mode == "reinforce":
        objective = log_prob * (target - baseline).detach()
    elif mode == "dynamics":
        objective = target
    else:
        raise ValueError(f"actor_loss: mode must be 'reinforce' or 'dynamics', got {mode=}")
    return -(weight.detach() * (objective + entropy_scale * entropy)).mean()
