"""DayDreaming and DreamerV2 agents: a world model plus an actor-critic trained in imagination (eqs. (7)-(10))."""

from __future__ import annotations

import copy

import torch
from torch import nn

from simreal.constants import OBS_IMAGE

from . import losses
from .agent_base import Agent, _clip_and_step
from .config import BehaviorConfig, WorldModelConfig
from .explore import Disagreement, LatentCounts, ensemble_targets
from .nets import check_shape, full_precision, mlp
from .rssm import RSSMState
from .world_model import Representation, WorldModel


class Actor(nn.Module):
    """Eq. (7b): q_a(a~_t | z~_t, h_t), a Gaussian with mean tanh(mu) and std in [min_std, max_std].

    Actions sent to the env and to the model are clipped to [-1, 1] (the
    clip is part of the environment; log-probs are of the unclipped sample).
    DreamerV2 uses a truncated normal; this is the simpler clipped Gaussian.
    """

    def __init__(self, feature_dim: int, action_dim: int, units: int, layers: int, min_std: float, max_std: float):
        super().__init__()
        self.net = mlp(feature_dim, 2 * action_dim, units, layers)
        self.action_dim, self.min_std, self.max_std = action_dim, min_std, max_std

    def forward(self, features: torch.Tensor) -> torch.distributions.Normal:
        mean, std = self.net(features).chunk(2, -1)
        std = (self.max_std - self.min_std) * torch.sigmoid(std + 2.0) + self.min_std
        return torch.distributions.Normal(torch.tanh(mean), std)


class Critic(nn.Module):
    """Eq. (7a): q_v(v~_t | z~_t, h_t), a unit-variance Gaussian; forward returns its mean (...,)."""

    def __init__(self, feature_dim: int, units: int, layers: int):
        super().__init__()
        self.net = mlp(feature_dim, 1, units, layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features).squeeze(-1)


class DreamerAgent(Agent):
    """DayDreaming (``representation='contrastive'``) or DreamerV2 (``'reconstruction'``)."""

    def __init__(self, wm_cfg: WorldModelConfig, ac_cfg: BehaviorConfig, action_dim: int,
                 representation: Representation, image_hw: tuple[int, int] = (64, 64)):
        super().__init__()
        self.name = "daydreaming" if representation == "contrastive" else "dreamerv2"
        self.wm_cfg, self.ac_cfg, self.action_dim = wm_cfg, ac_cfg, action_dim
        self.world_model = WorldModel(wm_cfg, action_dim, representation, image_hw)
        feat = self.world_model.rssm.feature_dim
        self.actor = Actor(feat, action_dim, wm_cfg.mlp_units, wm_cfg.mlp_layers, ac_cfg.actor_min_std,
                           ac_cfg.actor_max_std)
        self.critic = Critic(feat, wm_cfg.mlp_units, wm_cfg.mlp_layers)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.explorer: Disagreement | None = None
        if ac_cfg.intrinsic_scale > 0.0:
            by_reward = ac_cfg.disagreement_target == "reward"
            self.explorer = Disagreement(feat, 1 if by_reward else self.world_model.rssm.stoch_dim,
                                         ac_cfg.disagreement_models, ac_cfg.disagreement_units,
                                         normalise=not by_reward)
        self.counter: LatentCounts | None = None
        if ac_cfg.count_scale > 0.0:
            self.counter = LatentCounts(feat, ac_cfg.count_bits, ac_cfg.count_decay, ac_cfg.count_dims,
                                        ac_cfg.count_width, tables=ac_cfg.count_tables)
        self._build_optimizers()
        self._wm_loss = self.world_model_loss
        self._behavior_losses = self.behavior_losses

    def compile_updates(self, eager_random: bool = False, mode: str | None = None) -> None:
        """Compile the world-model loss and the imagination losses with ``torch.compile`` (inductor).

        The forward and backward graphs are compiled on the first update (minutes for the cpu preset, cached on disk
        by inductor for later processes); the crop, the optimizer steps and acting stay eager. The math is the same,
        but by default random draws inside the compiled code (the latent samples, the actor's noise) come from
        inductor's own generator, so a compiled run does not repeat an eager run's numbers (seeded compiled runs
        repeat each other). ``eager_random=True`` (inductor's ``fallback_random``) draws them as eager code does, so
        that the compiled update matches the eager one to float rounding (tested). ``mode`` is torch.compile's
        (``"reduce-overhead"``: CUDA graphs on a GPU, whose outputs the next update overwrites; for benchmarks).
        """
        options = {"fallback_random": True} if eager_random else None
        if mode is not None and options is not None:
            raise ValueError("compile_updates: eager_random and mode cannot be combined (torch.compile takes one)")
        self._wm_loss = torch.compile(self.world_model_loss, dynamic=False, options=options, mode=mode)
        self._behavior_losses = torch.compile(self.behavior_losses, dynamic=False, options=options, mode=mode)

    def parts(self) -> dict[str, list[nn.Module]]:
        out = {**self.world_model.parts(), "actor": [self.actor], "critic": [self.critic]}
        if self.explorer is not None:
            out["explore"] = [self.explorer]
        return out

    def _build_optimizers(self) -> None:
        def adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
            # fused: one kernel over all tensors (CPU and CUDA; agents live on one of them). A world-model step took
            # 1.1 ms instead of 3.2 (cpu preset) and 16 ms instead of 43 (paper) on the 2-core Xeon of 2026-12-17.
            return torch.optim.Adam(params, lr=lr, eps=self.wm_cfg.adam_eps, fused=True)

        self._wm_params = self.world_model.trainable_parameters()
        self._actor_params = [p for p in self.actor.parameters() if p.requires_grad]
        self._critic_params = [p for p in self.critic.parameters() if p.requires_grad]
        self._explore_params = [p for p in self.explorer.parameters() if p.requires_grad] if self.explorer else []
        self.optimizers = {}
        for key, params, lr in (("world_model", self._wm_params, self.wm_cfg.lr),
                                ("actor", self._actor_params, self.ac_cfg.actor_lr),
                                ("critic", self._critic_params, self.ac_cfg.critic_lr),
                                ("explore", self._explore_params, self.ac_cfg.disagreement_lr)):
            if params:
                self.optimizers[key] = adam(params, lr)

    # ----- acting ------------------------------------------------------------------------------------------------
    def initial_state(self, batch: int) -> tuple[RSSMState, torch.Tensor]:
        return self.world_model.rssm.initial(batch), torch.zeros(batch, self.action_dim, device=self.device)

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], is_first: torch.Tensor, state: tuple[RSSMState, torch.Tensor] | None,
            explore: bool, noise: torch.Tensor | None = None) -> tuple[torch.Tensor, tuple[RSSMState, torch.Tensor]]:
        images = obs[OBS_IMAGE]
        B = images.shape[0]
        if state is None:
            state = self.initial_state(B)
        latent, prev_action = state
        embed = self.world_model.embed(images)
        latent = self.world_model.rssm.observe_step(latent, prev_action, embed, is_first)
        dist = self.actor(latent.features())
        if not explore:
            action = dist.mean
        elif noise is None:
            action = dist.sample()
        else:
            check_shape("act noise (B, A)", noise, tuple(dist.mean.shape))
            action = dist.mean + dist.stddev * noise
        action = action.clamp(-1.0, 1.0)
        return action, (latent, action)

    # ----- updates -----------------------------------------------------------------------------------------------
    def autocast(self) -> torch.autocast:
        """The updates' forward-pass context: bf16 autocast with ``WorldModelConfig.precision='bfloat16'``, else off.

        Backward passes and optimizer steps run outside it, on the float32 weights (mixed precision). The autocast
        is that of the agent's device (``cpu`` or ``cuda``).
        """
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.wm_cfg.precision == "bfloat16")

    def world_model_loss(self, batch: dict[str, torch.Tensor], view_online: torch.Tensor,
                         view_momentum: torch.Tensor | None) -> tuple[torch.Tensor, RSSMState, dict[str, torch.Tensor]]:
        """:meth:`WorldModel.loss_from_views` (eq. (6)) in the configured precision: the part ``--compile`` compiles."""
        with self.autocast():
            return self.world_model.loss_from_views(batch, view_online, view_momentum)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One world-model update (eq. (6)) then one imagination + actor-critic update (eqs. (7)-(10))."""
        metrics = self.update_world_model(batch)[1]
        metrics.update(self.update_behavior(self._last_post, batch.get("is_terminal")))
        return metrics

    def update_world_model(self, batch: dict[str, torch.Tensor]) -> tuple[RSSMState, dict[str, torch.Tensor]]:
        views = self.world_model.views(batch["image"])
        loss, post, metrics = self._wm_loss(batch, *views)
        if "world_model" in self.optimizers:
            opt = self.optimizers["world_model"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            metrics["wm/grad_norm"] = _clip_and_step(opt, self._wm_params, self.wm_cfg.grad_clip_norm)
            self.world_model.update_momentum()
        self._last_post = post.detach()
        if "explore" in self.optimizers:
            e_loss = self.explorer.loss(*ensemble_targets(self._last_post, batch["reward"], batch["is_first"],
                                                          self.ac_cfg.disagreement_target))
            opt = self.optimizers["explore"]
            opt.zero_grad(set_to_none=True)
            e_loss.backward()
            metrics["explore/grad_norm"] = _clip_and_step(opt, self._explore_params, self.wm_cfg.grad_clip_norm)
            metrics["explore/loss"] = e_loss.detach()
        if self.counter is not None:
            self.counter.update(self._last_post.features())
            metrics["explore/count_cells"] = self.counter.occupied_cells()
        return self._last_post, metrics

    def imagine(self, start: RSSMState, horizon: int) -> dict[str, torch.Tensor]:
        """Roll the prior (eqs. (1a), (1b)) forward ``horizon`` steps from ``start`` (N, ...) with the actor (eq. (7b)).

        Returns features (H+1, N, F), log_prob (H, N), entropy (H, N). With
        ``actor_grad='reinforce'`` the dynamics run without gradients (only the
        actor's log-probs need them); with ``'dynamics'`` gradients flow through
        the sampled actions (reparameterised) and the model.
        """
        rssm = self.world_model.rssm
        through_dynamics = self.ac_cfg.actor_grad == "dynamics"
        state = start
        feats = [state.features()]
        log_probs, entropies = [], []
        for _ in range(horizon):
            dist = self.actor(feats[-1] if through_dynamics else feats[-1].detach())
            action = dist.rsample() if through_dynamics else dist.sample()
            log_probs.append(dist.log_prob(action.detach()).sum(-1))
            entropies.append(dist.entropy().sum(-1))
            with torch.set_grad_enabled(through_dynamics):
                state, _ = rssm.imagine_step(state, action.clamp(-1.0, 1.0))
            feats.append(state.features())
        return {"features": torch.stack(feats, 0), "log_prob": torch.stack(log_probs, 0),
                "entropy": torch.stack(entropies, 0)}

    def imagined_targets(self, feats: torch.Tensor, is_terminal: torch.Tensor | None = None,
                         update_norm: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rewards (eq. (4)), slow-critic values, lambda-returns (eq. (8)) and loss weights of an imagined rollout.

        feats: (H+1, N, F) imagined features. Returns reward (H, N), slow value (H+1, N), V_lambda (H, N) and
        the cumulative imagined discount (H, N, no gradient; zero where the start state was terminal). With
        ``actor_grad='dynamics'`` the first three carry gradients to ``feats``. With an exploration ensemble
        (``intrinsic_scale > 0``) the reward includes ``intrinsic_scale`` times its disagreement (with a gradient
        to ``feats`` only if ``intrinsic_grad``; ``update_norm`` updates its running mean), and with a count table
        (``count_scale > 0``) ``count_scale`` times its count bonus (no gradient); ``reward_offset`` is added to
        every step's reward.
        """
        cfg = self.ac_cfg
        N = feats.shape[1]
        with torch.set_grad_enabled(cfg.actor_grad == "dynamics"):
            reward, cont_logit = self.world_model.heads(feats[1:])  # (H, N), eq. (4)
            if self.explorer is not None:
                with full_precision(feats.device.type):  # the ensemble's spread in float32 under bf16 autocast
                    bonus = self.explorer.intrinsic_reward(feats[1:], update_norm, grad=cfg.intrinsic_grad)
                reward = reward + cfg.intrinsic_scale * bonus
            if self.counter is not None:
                reward = reward + cfg.count_scale * self.counter.intrinsic_reward(feats[1:])
            if cfg.reward_offset != 0.0:
                reward = reward + cfg.reward_offset
            cont = torch.sigmoid(cont_logit) if cont_logit is not None else torch.ones_like(reward)
            discount = cfg.discount * cont  # (H, N)
            slow_value = self.slow_critic(feats)  # (H+1, N); slow critic weights have requires_grad=False
        target = losses.lambda_return(reward, slow_value, discount, cfg.lambda_)  # (H, N), eq. (8)
        with torch.no_grad():
            start_cont = torch.ones_like(discount[:1])
            if is_terminal is not None:
                start_cont = (~is_terminal.reshape(1, N)).to(discount.dtype)
            weight = torch.cat([start_cont, discount[:-1]], 0).cumprod(0)  # (H, N)
        return reward, slow_value, target, weight

    def behavior_losses(self, start_deter: torch.Tensor, start_stoch: torch.Tensor,
                        is_terminal: torch.Tensor | None = None,
                        ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """Eqs. (7)-(10): the actor and critic losses of imagined rollouts of length H from N start states.

        start_deter (N, D), start_stoch (N, G*C): detached posterior states; ``is_terminal`` (N,) or None.
        Returns ``(actor loss, critic loss, detached metrics)``: the part ``--compile`` compiles.
        """
        cfg = self.ac_cfg
        with self.autocast():
            imag = self.imagine(RSSMState(start_deter, start_stoch), cfg.imag_horizon)
            feats = imag["features"]  # (H+1, N, F)
            H, N = feats.shape[0] - 1, feats.shape[1]
            check_shape(f"imagined features (H+1, N = {H + 1}, {N})", feats,
                        (H + 1, N, self.world_model.rssm.feature_dim))
            reward, slow_value, target, weight = self.imagined_targets(feats, is_terminal, update_norm=True)
            a_loss = losses.actor_loss(imag["log_prob"], imag["entropy"], target, slow_value[:-1].detach(), weight,
                                       cfg.actor_entropy, cfg.actor_grad)  # eq. (10)
            value = self.critic(feats[:-1].detach())  # (H, N)
            c_loss = losses.critic_loss(value, target.detach(), weight)  # eq. (9)
        metrics = {"actor/loss": a_loss.detach(), "critic/loss": c_loss.detach(), "critic/value": value.mean().detach(),
                   "actor/entropy": imag["entropy"].mean().detach(),
                   "actor/imag_reward": reward.mean().detach(),  # includes the exploration bonus, if any
                   "actor/lambda_return": target.mean().detach()}
        return a_loss, c_loss, metrics

    def update_behavior(self, post: RSSMState, is_terminal: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Eqs. (7)-(10) on imagined rollouts of length H from every posterior state of the batch.

        ``is_terminal`` (B, T), where given, marks start states that ended their
        episode (out of area): their imagined rollouts get zero weight in the
        actor and critic losses (DreamerV2's ``true_first``), since nothing
        follows a terminal state in the real env.

        With ``actor_grad='dynamics'`` the slow critic's values v(s_tau) that
        bootstrap V_lambda are evaluated *with* gradients to the imagined
        features (the slow critic's own weights stay fixed), as in DreamerV2:
        otherwise the actor only sees the H imagined rewards and continue flags
        and none of the critic's long-horizon information.

        One backward pass serves both losses: the actor loss reaches no critic
        weight (V_lambda bootstraps from the slow critic) and the critic loss
        no actor weight (its inputs and target are detached), and only the
        actor's and critic's weights receive gradients (not the world model's,
        which ``actor_grad='dynamics'`` differentiates through).
        """
        start = post.detach().flatten()  # (N = B*T, ...)
        terminal = is_terminal.reshape(-1) if is_terminal is not None else None
        a_loss, c_loss, metrics = self._behavior_losses(start.deter, start.stoch, terminal)
        terms, params = [], []
        if "actor" in self.optimizers:
            terms.append(a_loss)
            params += self._actor_params
        else:
            del metrics["actor/loss"]
        if "critic" in self.optimizers:
            terms.append(c_loss)
            params += self._critic_params
        else:
            del metrics["critic/loss"], metrics["critic/value"]
        if terms:
            grads = torch.autograd.grad(sum(terms), params, allow_unused=True)
            for p, g in zip(params, grads):
                p.grad = g
        for key, key_params in (("actor", self._actor_params), ("critic", self._critic_params)):
            if key in self.optimizers:
                metrics[f"{key}/grad_norm"] = _clip_and_step(self.optimizers[key], key_params,
                                                             self.wm_cfg.grad_clip_norm)
        self.update_count += 1
        if int(self.update_count) % self.ac_cfg.slow_critic_every == 0:
            self.slow_critic.load_state_dict(self.critic.state_dict())
        if self.explorer is not None:
            metrics["explore/disagreement"] = self.explorer.reward_mean.clone()
        return metrics
