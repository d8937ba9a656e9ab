"""The recurrent state-space model, eq. (1) of the DayDreaming paper, with 32 x 32 categorical latents.

    h_t = f(h_{t-1}, a_{t-1}, z_{t-1})      (1a)  :meth:`RSSM.deterministic_step`
    z~_t ~ p(z~_t | h_t)                    (1b)  :meth:`RSSM.prior_logits`
    z_t  ~ q(z_t | h_t, o_t)                (1c)  :meth:`RSSM.posterior_logits`

Sequences are batch-major ``(B, T, ...)``. Frame t carries the action a_{t-1}
that led to it (constants.py frame convention), so the action at frame t is
exactly the one eq. (1a) consumes. Where ``is_first`` is set the state
(h, z) and the action are reset to zero before the step.

Speed: :meth:`RSSM.observe` runs everything that does not depend on the
recurrence outside the time loop (action and embedding projections for all T
at once, prior logits for all T after the loop), and fuses the two matmuls
that read h_t (the GRU's recurrent projection for step t+1 and the
posterior's h projection for step t) into one.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .nets import FloatLinear, check_shape, elu, full_precision


@dataclass
class RSSMState:
    """Latent state; tensors have leading dims ``(B,)`` for one step or ``(B, T)`` for sequences."""

    deter: torch.Tensor  # (..., D) h_t
    stoch: torch.Tensor  # (..., G*C) z_t as flattened one-hot (straight-through)

    def features(self) -> torch.Tensor:
        """s_t = concat(h_t, z_t), the input of every head and of the actor and critic."""
        return torch.cat([self.deter, self.stoch], -1)

    def detach(self) -> "RSSMState":
        return RSSMState(self.deter.detach(), self.stoch.detach())

    def flatten(self) -> "RSSMState":
        """(B, T, ...) -> (B*T, ...)."""
        return RSSMState(self.deter.flatten(0, 1), self.stoch.flatten(0, 1))


def sample_straight_through(logits: torch.Tensor, unimix: float = 0.0, generator: torch.Generator | None = None,
                            ) -> tuple[torch.Tensor, torch.Tensor]:
    """One-hot sample of categoricals with straight-through gradients.

    logits: (..., G, C). Returns ``(sample, logits)``: the sample is
    ``onehot + probs - sg(probs)`` with shape (..., G, C) (value one-hot,
    gradient of the probabilities), and the logits are those actually sampled
    from (after the optional uniform mix ``probs = (1 - u) softmax + u / C``).

    Sampling is by inverting the CDF with one uniform per categorical: class k
    is drawn when cdf_{k-1} <= u < cdf_k (u in [0, 1) scaled by cdf_C), i.e. k = #{c : cdf_c <= u}. That needs
    C times fewer random numbers than Gumbel-max and no logarithms (the
    sampler was ~5% of an update); a zero-probability class is never drawn.
    """
    probs = logits.softmax(-1)
    if unimix > 0.0:
        probs = (1.0 - unimix) * probs + unimix / logits.shape[-1]
        logits = probs.log()
    with torch.no_grad():
        cdf = probs.cumsum(-1)
        uniform = torch.rand(probs.shape[:-1] + (1,), generator=generator, dtype=probs.dtype, device=probs.device)
        index = (cdf <= uniform * cdf[..., -1:]).sum(-1, keepdim=True).clamp_(max=probs.shape[-1] - 1)
        onehot = torch.zeros_like(probs).scatter_(-1, index, 1.0)
    return onehot + probs - probs.detach(), logits


def mix_logits(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """Logits of the uniform-mixed categorical (identity when ``unimix`` is 0)."""
    if unimix <= 0.0:
        return logits
    probs = (1.0 - unimix) * logits.softmax(-1) + unimix / logits.shape[-1]
    return probs.log()


class RSSM(nn.Module):
    """DreamerV2-style RSSM (GRU with update-gate bias -1) and categorical prior/posterior."""

    def __init__(self, action_dim: int, embed_dim: int, deter_dim: int, hidden_dim: int, groups: int, classes: int,
                 unimix: float = 0.0):
        super().__init__()
        self.action_dim, self.embed_dim = action_dim, embed_dim
        self.deter_dim, self.hidden_dim = deter_dim, hidden_dim
        self.groups, self.classes = groups, classes
        self.stoch_dim = groups * classes
        self.unimix = unimix
        # (1a): x = elu(W_z z_{t-1} + W_a a_{t-1} + b); GRU on (x, h_{t-1}).
        self.in_stoch = nn.Linear(self.stoch_dim, hidden_dim, bias=False)
        self.in_action = nn.Linear(action_dim, hidden_dim)
        self.gru_x = nn.Linear(hidden_dim, 3 * deter_dim)
        # One matmul for everything that reads h: the GRU's recurrent part (3D) and the posterior's h part (hidden).
        self.h_proj = nn.Linear(deter_dim, 3 * deter_dim + hidden_dim, bias=False)
        # (1b) prior MLP on h_t.
        self.prior_hidden = nn.Linear(deter_dim, hidden_dim)
        self.prior_out = FloatLinear(hidden_dim, self.stoch_dim)  # float32 logits under bf16 autocast
        # (1c) posterior MLP on (h_t, e_t): W_h h (inside h_proj) + W_e e + b.
        self.post_embed = nn.Linear(embed_dim, hidden_dim)
        self.post_out = FloatLinear(hidden_dim, self.stoch_dim)

    @property
    def feature_dim(self) -> int:
        return self.deter_dim + self.stoch_dim

    def initial(self, batch: int) -> RSSMState:
        device = self.prior_out.weight.device
        return RSSMState(torch.zeros(batch, self.deter_dim, device=device), torch.zeros(batch, self.stoch_dim, device=device))

    # ----- eq. (1a) -------------------------------------------------------------------------------------------
    def _gru(self, x_proj: torch.Tensor, h_proj: torch.Tensor, deter: torch.Tensor) -> torch.Tensor:
        reset, cand, update = (x_proj + h_proj).chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * deter

    def deterministic_step(self, deter: torch.Tensor, stoch: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Eq. (1a): h_t = f(h_{t-1}, a_{t-1}, z_{t-1}), a GRU. Shapes (B, D), (B, G*C), (B, A) -> (B, D)."""
        x = elu(self.in_stoch(stoch) + self.in_action(action))
        h_part = F.linear(deter, self.h_proj.weight[: 3 * self.deter_dim])
        return self._gru(self.gru_x(x), h_part, deter)

    # ----- eq. (1b) -------------------------------------------------------------------------------------------
    def prior_logits(self, deter: torch.Tensor) -> torch.Tensor:
        """Eq. (1b): logits of the prior p(z~_t | h_t). (..., D) -> (..., G, C)."""
        x = elu(self.prior_hidden(deter))
        return self.prior_out(x).unflatten(-1, (self.groups, self.classes))

    # ----- eq. (1c) -------------------------------------------------------------------------------------------
    def posterior_logits(self, deter: torch.Tensor, embed: torch.Tensor) -> torch.Tensor:
        """Eq. (1c): logits of the posterior q(z_t | h_t, o_t), o_t seen through its embedding. -> (..., G, C)."""
        h_part = F.linear(deter, self.h_proj.weight[3 * self.deter_dim:])
        x = elu(h_part + self.post_embed(embed))
        return self.post_out(x).unflatten(-1, (self.groups, self.classes))

    # ----- single steps ---------------------------------------------------------------------------------------
    def imagine_step(self, state: RSSMState, action: torch.Tensor) -> tuple[RSSMState, torch.Tensor]:
        """Eqs. (1a) + (1b): one imagined step. Returns the prior state and its logits (B, G, C)."""
        deter = self.deterministic_step(state.deter, state.stoch, action)
        logits = self.prior_logits(deter)
        sample, logits = sample_straight_through(logits, self.unimix)
        return RSSMState(deter, sample.flatten(-2)), logits

    def observe_step(self, state: RSSMState, action: torch.Tensor, embed: torch.Tensor, is_first: torch.Tensor,
                     ) -> RSSMState:
        """Eqs. (1a) + (1c) for acting: one filtered step from an observation embedding. is_first: (B,) bool."""
        B = embed.shape[0]
        check_shape(f"observe_step action (B = {B})", action, (B, self.action_dim))
        keep = (~is_first).float()[:, None]
        deter = self.deterministic_step(state.deter * keep, state.stoch * keep, action * keep)
        logits = self.posterior_logits(deter, embed)
        sample, _ = sample_straight_through(logits, self.unimix)
        return RSSMState(deter, sample.flatten(-2))

    # ----- sequences ------------------------------------------------------------------------------------------
    def observe(self, embed: torch.Tensor, action: torch.Tensor, is_first: torch.Tensor,
                state: RSSMState | None = None) -> tuple[RSSMState, torch.Tensor, torch.Tensor]:
        """Filter a sequence with eq. (1): posterior states for every step.

        embed (B, T, E), action (B, T, A) with action[:, t] = a_{t-1}, is_first (B, T) bool.
        Returns ``(post, post_logits, prior_logits)``: states with (B, T, ...) tensors,
        and logits (B, T, G, C) of the posterior and the prior at every step.
        """
        B, T = embed.shape[:2]
        check_shape(f"observe embed (B, T = {B}, {T})", embed, (B, T, self.embed_dim))
        check_shape(f"observe action (B, T = {B}, {T})", action, (B, T, self.action_dim))
        check_shape(f"observe is_first (B, T = {B}, {T})", is_first, (B, T))
        state = state or self.initial(B)
        keep = (~is_first).to(embed.dtype)  # (B, T)
        # Everything that does not depend on the recurrence, for all T at once.
        act_proj = self.in_action(action * keep[..., None])  # (B, T, hidden)
        emb_proj = self.post_embed(embed)  # (B, T, hidden)
        D = self.deter_dim
        deter, stoch = state.deter, state.stoch
        deters, stochs, post_logits = [], [], []
        # The recurrence multiplies (B, .) matrices, B = 16 in the cpu preset: at that size bf16 matmuls ran 3x slower
        # than float32 on this CPU (the filter's forward + backward took 40 ms instead of 28), so it stays float32
        # under bf16 autocast; the projections above and the prior below, batched over B*T, keep the autocast.
        with full_precision(embed.device.type):
            h_all = F.linear(deter, self.h_proj.weight)  # (B, 3D + hidden) for the initial state
            for t in range(T):
                k = keep[:, t, None]
                # A reset (is_first) zeroes h_{t-1}, its projection (no bias) and z_{t-1}.
                deter, stoch, h_all = deter * k, stoch * k, h_all * k
                x = elu(self.in_stoch(stoch) + act_proj[:, t])
                deter = self._gru(self.gru_x(x), h_all[:, : 3 * D], deter)
                h_all = F.linear(deter, self.h_proj.weight)
                logits = self.post_out(elu(h_all[:, 3 * D:] + emb_proj[:, t])).unflatten(-1, (self.groups,
                                                                                              self.classes))
                sample, logits = sample_straight_through(logits, self.unimix)
                stoch = sample.flatten(-2)
                deters.append(deter)
                stochs.append(stoch)
                post_logits.append(logits)
        deter_bt = torch.stack(deters, 1)  # (B, T, D)
        post = RSSMState(deter_bt, torch.stack(stochs, 1))
        prior_logits = mix_logits(self.prior_logits(deter_bt), self.unimix)  # (B, T, G, C), batched over T
        return post, torch.stack(post_logits, 1), prior_logits
