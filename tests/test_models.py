"""Unit tests of simreal.models: shapes and masks, the equations against hand computations, gradients,
learning on a fixed dataset, determinism, replay, configs, save/load round trips."""

from __future__ import annotations

import ast
import copy
import dataclasses
import inspect
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from simreal.constants import KEY_IMAGE, OBS_IMAGE
from simreal.models import config as config_mod
from simreal.models import losses
from simreal.models.agents import make_agent
from simreal.models.config import get_preset
from simreal.models.nets import (ConvEncoder, crop_padded, elu, mlp, pad_replicate, random_crop,
                                 random_crop_offsets, small_output_conv2d)
from simreal.models.replay import Replay, validate_episode
from simreal.models.rssm import RSSM, sample_straight_through

torch.set_num_threads(1)

AGENTS = ("daydreaming", "dreamerv2", "drqv2")


def dot_images(B: int, T: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Images of a dot moving with the actions (a small, learnable fixed dataset)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(10, 54, (B, 2))
    images = np.full((B, T, 64, 64, 3), 30, np.uint8)
    actions = np.zeros((B, T, 3), np.float32)
    for t in range(T):
        if t > 0:
            actions[:, t] = rng.uniform(-1, 1, (B, 3))
            pos = np.clip(pos + 3 * actions[:, t, :2], 4, 59)
        for b in range(B):
            y, x = pos[b].astype(int)
            images[b, t, y - 3:y + 4, x - 3:x + 4] = (220, 40, 40)
    return torch.from_numpy(images), torch.from_numpy(actions)


def seq_batch(B: int = 4, T: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    images, actions = dot_images(B, T, seed)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    reward = torch.linspace(0, 1, T).repeat(B, 1)
    is_terminal = torch.zeros(B, T, dtype=torch.bool)
    is_terminal[0, -1] = True
    return {"image": images, "action": actions, "reward": reward, "is_first": is_first, "is_terminal": is_terminal}


def drq_batch(B: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    images, actions = dot_images(B, 2, seed)
    return {"image": images[:, 0].contiguous(), "next_image": images[:, 1].contiguous(), "action": actions[:, 1],
            "reward": torch.rand(B, generator=torch.Generator().manual_seed(seed)), "discount": torch.full((B,), 0.97)}


def batch_for(name: str, seed: int = 0) -> dict[str, torch.Tensor]:
    return drq_batch(seed=seed) if name == "drqv2" else seq_batch(seed=seed)


# ----- shapes and masks ----------------------------------------------------------------------------------------------

def test_observe_shapes_and_shape_errors_name_the_dims():
    rssm = RSSM(action_dim=3, embed_dim=10, deter_dim=6, hidden_dim=5, groups=4, classes=3)
    B, T = 2, 5
    post, post_logits, prior_logits = rssm.observe(torch.randn(B, T, 10), torch.randn(B, T, 3),
                                                   torch.zeros(B, T, dtype=torch.bool))
    assert post.deter.shape == (B, T, 6) and post.stoch.shape == (B, T, 12)
    assert post_logits.shape == prior_logits.shape == (B, T, 4, 3)
    assert post.features().shape == (B, T, 6 + 12)
    # stoch is one-hot per group in value
    groups = post.stoch.detach().reshape(B, T, 4, 3)
    torch.testing.assert_close(groups.sum(-1), torch.ones(B, T, 4))
    assert torch.equal(groups.round(), groups.round().abs()) and ((groups - groups.round()).abs() < 1e-6).all()
    with pytest.raises(ValueError, match=r"B, T = 2, 5.*\(2, 5, 3\).*\(2, 5, 2\)"):
        rssm.observe(torch.randn(B, T, 10), torch.randn(B, T, 2), torch.zeros(B, T, dtype=torch.bool))


def test_is_first_resets_the_state():
    torch.manual_seed(0)
    rssm = RSSM(action_dim=2, embed_dim=7, deter_dim=8, hidden_dim=6, groups=3, classes=4)
    B, T, reset_at = 3, 6, 3
    embed_a, embed_b = torch.randn(B, T, 7), torch.randn(B, T, 7)
    embed_b[:, reset_at:] = embed_a[:, reset_at:]  # same future, different past
    actions_a, actions_b = torch.randn(B, T, 2), torch.randn(B, T, 2)
    actions_b[:, reset_at + 1:] = actions_a[:, reset_at + 1:]
    first = torch.zeros(B, T, dtype=torch.bool)
    first[:, 0] = first[:, reset_at] = True
    post_a, logits_a, _ = rssm.observe(embed_a, actions_a, first)
    post_b, logits_b, _ = rssm.observe(embed_b, actions_b, first)
    # Before the reset the histories differ; at the reset h and the posterior no longer depend on them.
    assert not torch.allclose(post_a.deter[:, reset_at - 1], post_b.deter[:, reset_at - 1])
    torch.testing.assert_close(post_a.deter[:, reset_at], post_b.deter[:, reset_at])
    torch.testing.assert_close(logits_a[:, reset_at], logits_b[:, reset_at])
    # ...and h after a reset is f(0, 0, 0), the same as at t = 0 of a fresh sequence.
    torch.testing.assert_close(post_a.deter[:, reset_at], rssm.deterministic_step(
        torch.zeros(B, 8), torch.zeros(B, 12), torch.zeros(B, 2)))


def test_observe_equals_step_by_step_filtering():
    torch.manual_seed(1)
    rssm = RSSM(action_dim=3, embed_dim=9, deter_dim=8, hidden_dim=6, groups=4, classes=5, unimix=0.01)
    B, T = 2, 5
    embed, action = torch.randn(B, T, 9), torch.randn(B, T, 3)
    first = torch.zeros(B, T, dtype=torch.bool)
    first[:, 0] = True
    first[1, 2] = True
    torch.manual_seed(5)
    post, _, prior_logits = rssm.observe(embed, action, first)
    torch.manual_seed(5)
    state = rssm.initial(B)
    for t in range(T):
        state = rssm.observe_step(state, action[:, t], embed[:, t], first[:, t])
        torch.testing.assert_close(state.deter, post.deter[:, t])
        torch.testing.assert_close(state.stoch, post.stoch[:, t])
    assert prior_logits.shape == (B, T, 4, 5)


def test_straight_through_sample_is_onehot_with_probability_gradients():
    logits = torch.randn(5, 4, 6, requires_grad=True)
    sample, _ = sample_straight_through(logits)
    torch.testing.assert_close(sample.detach().sum(-1), torch.ones(5, 4))
    assert ((sample.detach() - sample.detach().round()).abs() < 1e-6).all()
    weights = torch.randn(5, 4, 6)
    (sample * weights).sum().backward()
    probs_logits = logits.detach().clone().requires_grad_(True)
    (probs_logits.softmax(-1) * weights).sum().backward()
    torch.testing.assert_close(logits.grad, probs_logits.grad)


def test_random_crop_shifts_each_image_within_pad():
    images = torch.arange(4 * 8 * 8 * 3, dtype=torch.int64).remainder(251).to(torch.uint8).reshape(4, 8, 8, 3)
    torch.manual_seed(0)
    out = random_crop(images, pad_px=2)
    assert out.shape == images.shape and out.dtype == torch.uint8
    for n in range(4):
        matches = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                   if torch.equal(out[n, 2:6, 2:6], images[n, 2 + dy:6 + dy, 2 + dx:6 + dx])]
        assert matches, f"image {n} is not a shift within +-2 px"
    assert torch.equal(random_crop(images, pad_px=0), images)


def test_crop_matches_torch_replicate_pad_and_slice():
    images = torch.randint(0, 256, (6, 10, 12, 3), dtype=torch.uint8)
    padded = pad_replicate(images, 3)
    reference = torch.nn.functional.pad(images.permute(0, 3, 1, 2).float(), (3, 3, 3, 3), mode="replicate")
    assert torch.equal(padded.float(), reference.permute(0, 2, 3, 1))
    off_y, off_x = random_crop_offsets(6, 3, torch.Generator().manual_seed(1))
    out = crop_padded(padded, 3, off_y, off_x)
    for n in range(6):
        y, x = int(off_y[n]), int(off_x[n])
        assert torch.equal(out[n], padded[n, y:y + 10, x:x + 12])
    views = random_crop(images, 3, torch.Generator().manual_seed(2), views=2)
    assert len(views) == 2 and not torch.equal(views[0], views[1])


def test_fast_elu_matches_torch_elu_values_and_gradients():
    x = (torch.randn(2000, dtype=torch.float64) * 3).float()
    x[:3] = torch.tensor([0.0, -1e-6, 1e-6])
    x_ref = x.clone().requires_grad_(True)
    x_fast = x.clone().requires_grad_(True)
    weights = torch.randn(2000)
    (torch.nn.functional.elu(x_ref) * weights).sum().backward()
    y = elu(x_fast)
    (y * weights).sum().backward()
    torch.testing.assert_close(y, torch.nn.functional.elu(x), atol=1e-7, rtol=1e-6)
    torch.testing.assert_close(x_fast.grad, x_ref.grad, atol=1e-7, rtol=1e-6)


@pytest.mark.parametrize("shape, kernel, stride, bias, channels_last", [
    ((5, 7, 6, 6), 4, 2, True, True),  # the encoder's last conv: 2 x 2 out
    ((3, 4, 9, 7), 3, 2, False, False),  # 4 x 3 out, no bias, NCHW input
    ((2, 3, 8, 10), (3, 2), (1, 3), True, True),  # non-square kernel and stride, 6 x 3 out
])
def test_small_output_conv2d_matches_conv2d_values_and_gradients(shape, kernel, stride, bias, channels_last):
    gen = torch.Generator().manual_seed(0)
    n, c, h, w = shape
    kh, kw = (kernel, kernel) if isinstance(kernel, int) else kernel
    stride2 = (stride, stride) if isinstance(stride, int) else stride
    conv = torch.nn.Conv2d(c, 5, (kh, kw), stride=stride2, bias=bias).double()
    x = torch.randn(shape, generator=gen, dtype=torch.float64)
    if channels_last:
        x, conv = x.contiguous(memory_format=torch.channels_last), conv.to(memory_format=torch.channels_last)
    x_ref, x_new = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    y_ref = conv(x_ref)
    conv_new = copy.deepcopy(conv)
    y_new = small_output_conv2d(x_new, conv_new.weight, conv_new.bias, conv_new.stride)
    torch.testing.assert_close(y_new, y_ref, atol=1e-12, rtol=1e-12)
    weights = torch.randn(y_ref.shape, generator=gen, dtype=torch.float64)
    (y_ref * weights).sum().backward()
    (y_new * weights).sum().backward()
    torch.testing.assert_close(x_new.grad, x_ref.grad, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(conv_new.weight.grad, conv.weight.grad, atol=1e-12, rtol=1e-12)
    if bias:
        torch.testing.assert_close(conv_new.bias.grad, conv.bias.grad, atol=1e-12, rtol=1e-12)
    assert torch.autograd.gradcheck(lambda a, wt: small_output_conv2d(a, wt, None, conv.stride),
                                    (x[:1, :2].clone().requires_grad_(True),
                                     conv.weight[:2, :2].detach().clone().requires_grad_(True)))


def test_conv_encoder_uses_im2col_only_for_the_last_conv_and_matches_plain_convs():
    encoder = ConvEncoder(depth=4)
    assert encoder.small_output == [False, False, False, True]  # outputs 31^2, 14^2, 6^2, 2^2 positions
    images = torch.rand(6, 3, 64, 64).sub(0.5).contiguous(memory_format=torch.channels_last)
    plain = copy.deepcopy(encoder)
    feats = encoder(images)
    feats_plain = plain.net(images).flatten(1)  # every conv through nn.Conv2d
    torch.testing.assert_close(feats, feats_plain, atol=1e-5, rtol=1e-5)
    feats.square().sum().backward()
    feats_plain.square().sum().backward()
    for p_new, p_plain in zip(encoder.parameters(), plain.parameters()):
        torch.testing.assert_close(p_new.grad, p_plain.grad, atol=1e-4, rtol=1e-4)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # computes in bf16, as nn.Conv2d does under autocast
        out_bf16 = encoder(images)
        out_bf16_plain = plain.net(images).flatten(1)
    assert out_bf16.dtype == out_bf16_plain.dtype == torch.bfloat16
    torch.testing.assert_close(out_bf16.float(), feats_plain.detach(), atol=0.05, rtol=0.05)
    encoder.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        encoder(images).float().square().sum().backward()
    for p in encoder.parameters():
        assert p.grad.dtype == torch.float32 and torch.isfinite(p.grad).all()


def test_straight_through_sampler_draws_with_the_categorical_probabilities():
    probs = torch.tensor([[0.5, 0.0, 0.3, 0.2], [0.0, 0.0, 0.0, 1.0], [0.25, 0.25, 0.25, 0.25]])
    logits = probs.clamp_min(1e-30).log().expand(20000, 3, 4)
    torch.manual_seed(0)
    sample, _ = sample_straight_through(logits)
    freq = sample.detach().mean(0)
    assert (freq[probs == 0] == 0).all()  # a zero-probability class is never drawn
    # 20,000 draws: the standard error of a frequency is <= 0.0036; 5 sigma
    torch.testing.assert_close(freq, probs, atol=0.018, rtol=0.0)


# ----- equations against hand computations ---------------------------------------------------------------------------

def test_elbo_loss_matches_hand_computation():
    kl, rep = torch.tensor(2.0), torch.tensor(3.0)
    reward_logp = torch.tensor([[-1.0, -3.0]])
    cont_logp = torch.tensor([[-0.5, -1.5]])
    # beta * KL - J^CO - J^R (means over the (B, T) steps), - log p(c)
    assert float(losses.elbo_loss(kl, rep, reward_logp, 0.5)) == pytest.approx(0.5 * 2 + 3 + 2)
    assert float(losses.elbo_loss(kl, rep, reward_logp, 1.0, cont_logp)) == pytest.approx(2 + 3 + 2 + 1)
    assert float(losses.elbo_loss(kl, rep, reward_logp, 1.0, None, reward_scale=10.0)) == pytest.approx(2 + 3 + 20)


def test_categorical_kl_matches_hand_computation():
    post = torch.tensor([[[1.0, 0.0, -1.0], [0.5, 0.5, 0.0]]])  # (1, G=2, C=3)
    prior = torch.tensor([[[0.0, 0.0, 0.0], [2.0, -1.0, 0.0]]])

    def softmax(xs):
        e = [math.exp(x) for x in xs]
        return [v / sum(e) for v in e]

    expected = 0.0
    for g in range(2):
        q, p = softmax(post[0, g].tolist()), softmax(prior[0, g].tolist())
        expected += sum(qi * (math.log(qi) - math.log(pi)) for qi, pi in zip(q, p))
    got = losses.categorical_kl(post, prior)
    assert got.shape == (1,)
    assert got.item() == pytest.approx(expected, rel=1e-5)
    # free nats and balancing: value is max(KL, free) whatever the balance
    loss, value = losses.kl_loss(post[None], prior[None], balance=0.8, free_nats=0.0)
    assert loss.item() == pytest.approx(expected, rel=1e-5) and value.item() == pytest.approx(expected, rel=1e-5)
    loss_free, _ = losses.kl_loss(post[None], prior[None], balance=0.8, free_nats=expected + 1.0)
    assert loss_free.item() == pytest.approx(expected + 1.0)


def test_kl_balance_splits_gradients_between_prior_and_posterior():
    post = torch.randn(2, 3, 4, requires_grad=True)
    prior = torch.randn(2, 3, 4, requires_grad=True)
    grads = {}
    for balance in (0.8, 0.5):
        post.grad = prior.grad = None
        losses.kl_loss(post, prior, balance, 0.0)[0].backward()
        grads[balance] = (post.grad.clone(), prior.grad.clone())
    # prior-side share 0.8 vs 0.5: prior gradient scales by 0.8/0.5, posterior by 0.2/0.5
    torch.testing.assert_close(grads[0.8][1], grads[0.5][1] * 0.8 / 0.5)
    torch.testing.assert_close(grads[0.8][0], grads[0.5][0] * 0.2 / 0.5)


def test_infonce_matches_hand_computation():
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    k = torch.tensor([[0.5, 0.2], [0.1, 0.9], [0.3, 0.3]])
    w = torch.tensor([[1.0, 0.5], [0.0, 2.0]])

    def score(i, j):
        return sum(q[i, a].item() * w[a, b].item() * k[j, b].item() for a in range(2) for b in range(2))

    def nce(negatives_of):
        total = 0.0
        for i in range(3):
            denom = sum(math.exp(score(i, j)) for j in negatives_of(i))
            total += -math.log(math.exp(score(i, i)) / denom)
        return total / 3

    loss, acc = losses.infonce_loss(q, k, w)
    assert loss.item() == pytest.approx(nce(lambda i: range(3)), rel=1e-5)
    groups = torch.tensor([0, 0, 1])  # sample 2 is alone in its sequence: its loss is 0
    loss_seq, _ = losses.infonce_loss(q, k, w, groups)
    assert loss_seq.item() == pytest.approx(nce(lambda i: [j for j in range(3) if groups[j] == groups[i]]), rel=1e-5)
    expected_acc = np.mean([max(range(3), key=lambda j: score(i, j)) == i for i in range(3)])
    assert acc.item() == pytest.approx(expected_acc)


def test_infonce_takes_no_gradient_through_the_key():
    q = torch.randn(4, 3, requires_grad=True)
    k = torch.randn(4, 3, requires_grad=True)
    losses.infonce_loss(q, k, torch.eye(3))[0].backward()
    assert q.grad is not None and k.grad is None


def test_lambda_return_equals_eq8_weighted_sum_of_n_step_returns():
    torch.manual_seed(0)
    H, N, gamma, lam = 5, 3, 0.9, 0.7
    reward, value = torch.randn(H, N), torch.randn(H + 1, N)
    discount = torch.full((H, N), gamma)
    got = losses.lambda_return(reward, value, discount, lam)
    assert got.shape == (H, N)
    for tau in range(H):
        horizon = H - tau  # steps left to the end of the imagined rollout

        def n_step(n):  # V_N^n(s_tau): n rewards then bootstrap
            return sum(gamma**i * reward[tau + i] for i in range(n)) + gamma**n * value[tau + n]

        expected = (1 - lam) * sum(lam ** (n - 1) * n_step(n) for n in range(1, horizon)) \
            + lam ** (horizon - 1) * n_step(horizon)
        torch.testing.assert_close(got[tau], expected)


def test_lambda_return_shape_error_names_shapes():
    with pytest.raises(ValueError, match=r"\(3, 2\).*\(3, 2\).*\(3, 2\)"):
        losses.lambda_return(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 2), 0.95)


def test_actor_loss_reinforce_pushes_up_better_than_expected_actions():
    log_prob = torch.zeros(2, 1, requires_grad=True)
    target, baseline = torch.tensor([[2.0], [0.0]]), torch.tensor([[1.0], [1.0]])
    loss = losses.actor_loss(log_prob, torch.zeros(2, 1), target, baseline, torch.ones(2, 1), 0.0, "reinforce")
    loss.backward()
    assert log_prob.grad[0, 0] < 0 < log_prob.grad[1, 0]  # descent raises log q where V_lambda > v


def _zero_heads(agent) -> None:
    """Reward head 0 and continue head 1 everywhere, so only the critic can tell states apart."""
    wm = agent.world_model
    with torch.no_grad():
        for head, bias in ((wm.reward_head, 0.0), (wm.continue_head, 20.0)):
            for p in head.parameters():
                p.zero_()
            head[-1].bias.fill_(bias)


def test_dynamics_actor_gradient_flows_through_the_slow_critic():
    """actor_grad='dynamics' backpropagates V_lambda, which bootstraps from v(s_tau): with reward and continue
    heads constant, the actor's only learning signal is the (slow) critic's value of the states it reaches."""
    torch.manual_seed(0)
    cfg = get_preset("smoke")
    cfg.behavior.actor_grad = "dynamics"
    cfg.behavior.actor_entropy = 0.0  # the entropy bonus alone would also give the actor a gradient
    agent = make_agent("daydreaming", cfg, action_dim=3)
    _zero_heads(agent)
    post = agent.world_model.loss(seq_batch())[1].detach()
    slow_before = [p.detach().clone() for p in agent.slow_critic.parameters()]
    agent.update_behavior(post)
    grads = [p.grad for p in agent.actor.parameters()]
    assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0, \
        "no gradient from the critic's values reached the actor"
    assert all(p.grad is None and not p.requires_grad for p in agent.slow_critic.parameters())
    assert all(torch.equal(a, b) for a, b in zip(slow_before, agent.slow_critic.parameters()))


def test_imagination_from_terminal_start_states_gets_no_weight():
    """A rollout imagined from a terminal frame (the env ended there) must not train the critic."""
    torch.manual_seed(0)
    cfg = get_preset("smoke")
    agent = make_agent("daydreaming", cfg, action_dim=3)
    post = agent.world_model.loss(seq_batch())[1].detach()
    B, T = post.deter.shape[:2]
    agent.update_behavior(post, torch.ones(B, T, dtype=torch.bool))
    assert all(float(p.grad.abs().sum()) == 0.0 for p in agent.critic.parameters())
    agent.update_behavior(post, torch.zeros(B, T, dtype=torch.bool))
    assert any(float(p.grad.abs().sum()) > 0.0 for p in agent.critic.parameters())


# ----- gradients ------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, precision", [(a, "float32") for a in AGENTS]
                         + [("daydreaming", "bfloat16"), ("dreamerv2", "bfloat16")])
def test_gradients_reach_every_trainable_parameter(name, precision):
    torch.manual_seed(0)
    cfg = get_preset("smoke")
    cfg.world_model.kl_free_nats = 0.0  # below the free nats the KL (rightly) sends no gradient to the prior
    cfg.world_model.precision = precision
    agent = make_agent(name, cfg, action_dim=3)
    agent.update(batch_for(name))
    trained = {id(p) for opt in agent.optimizers.values() for g in opt.param_groups for p in g["params"]}
    names = {id(p): n for n, p in agent.named_parameters()}
    for opt in agent.optimizers.values():
        for group in opt.param_groups:
            for p in group["params"]:
                assert p.grad is not None and p.grad.abs().sum() > 0, f"no gradient reached {names[id(p)]}"
    untrained = [n for n, p in agent.named_parameters() if id(p) not in trained]
    allowed = ("momentum_", "slow_critic", "critic_target")
    assert all(any(a in n for a in allowed) for n in untrained), untrained
    if name == "daydreaming":
        momentum = list(agent.world_model.momentum_encoder.parameters()) + list(agent.world_model.momentum_proj.parameters())
        assert momentum and all(p.grad is None and not p.requires_grad for p in momentum)


def test_momentum_encoder_follows_the_online_encoder_by_ema():
    torch.manual_seed(0)
    agent = make_agent("daydreaming", get_preset("smoke"), action_dim=3)
    wm = agent.world_model
    before = [p.detach().clone() for p in wm.momentum_encoder.parameters()]
    agent.update(seq_batch())
    tau = wm.cfg.momentum_tau
    for p_old, p_m, p_online in zip(before, wm.momentum_encoder.parameters(), wm.encoder.parameters()):
        torch.testing.assert_close(p_m, (1 - tau) * p_old + tau * p_online)


@pytest.mark.parametrize("augment_online", [False, True])
def test_augment_online_false_filters_the_uncropped_images(augment_online):
    """augment_online=False: the RSSM posterior is exactly the filter of the uncropped embeddings (only the momentum
    view is cropped); with True the online view is cropped and the posterior differs."""
    from simreal.models.nets import preprocess_images

    cfg = get_preset("smoke")
    cfg.world_model.augment_online = augment_online
    cfg.world_model.crop_pad_px = 6
    torch.manual_seed(0)
    wm = make_agent("daydreaming", cfg, action_dim=3).world_model
    batch = seq_batch()
    B, T = batch["action"].shape[:2]
    with torch.no_grad():
        torch.manual_seed(1)
        _, post, _ = wm.loss(batch)
        torch.manual_seed(1)
        flat = batch["image"].flatten(0, 1)
        random_crop(flat, cfg.world_model.crop_pad_px)  # the momentum view's draw comes first in loss()
        embed = wm.encoder(preprocess_images(flat)).unflatten(0, (B, T))
        expected, _, _ = wm.rssm.observe(embed, batch["action"], batch["is_first"])
    same = torch.allclose(post.deter, expected.deter) and torch.equal(post.stoch, expected.stoch)
    assert same == (not augment_online)


@pytest.mark.parametrize("name", AGENTS)
def test_frozen_parts_do_not_change(name):
    torch.manual_seed(0)
    agent = make_agent(name, get_preset("smoke"), action_dim=3)
    agent.freeze(("encoder", "actor"))
    frozen = {n: p.detach().clone() for n, p in agent.named_parameters()
              if n.startswith(("encoder", "world_model.encoder.", "actor"))}
    others = {n: p.detach().clone() for n, p in agent.named_parameters() if n.startswith(("critic.", "world_model.rssm"))}
    agent.update(batch_for(name))
    for n, p in agent.named_parameters():
        if n in frozen:
            assert torch.equal(p, frozen[n]), f"frozen {n} changed"
    assert any(not torch.equal(p, others[n]) for n, p in agent.named_parameters() if n in others)
    with pytest.raises(ValueError, match="unknown part"):
        agent.freeze(("nonexistent",))


# ----- learning and determinism -------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["daydreaming", "dreamerv2"])
def test_world_model_loss_falls_on_a_fixed_dataset(name):
    torch.manual_seed(0)
    cfg = get_preset("smoke")
    cfg.world_model.kl_free_nats = 0.0
    cfg.world_model.lr = 3e-3
    agent = make_agent(name, cfg, action_dim=3)
    batch = seq_batch(B=4, T=8, seed=3)
    values, rep = [], []
    image_nll_floor = 64 * 64 * 3 * 0.5 * math.log(2 * math.pi)  # constant of the unit-variance Gaussian
    for _ in range(50):
        _, metrics = agent.update_world_model(batch)
        values.append(float(metrics["wm/loss"]))
        rep.append(float(metrics["wm/contrast_loss"]) if name == "daydreaming"
                   else float(metrics["wm/image_nll"]) - image_nll_floor)
    assert np.mean(values[-5:]) < np.mean(values[:5]) - 0.5, values
    assert np.mean(rep[-5:]) < 0.9 * np.mean(rep[:5]), rep


@pytest.mark.parametrize("name", AGENTS)
def test_first_updates_are_deterministic_given_a_seed(name):
    runs = []
    for _ in range(2):
        torch.manual_seed(123)
        agent = make_agent(name, get_preset("smoke"), action_dim=3)
        metrics = [agent.update(batch_for(name, seed=s)) for s in range(2)]
        runs.append((agent.state_dict(), metrics))
    (sd_a, m_a), (sd_b, m_b) = runs
    for key in sd_a:
        assert torch.equal(sd_a[key], sd_b[key]), key
    for step_a, step_b in zip(m_a, m_b):
        assert step_a.keys() == step_b.keys()
        for key in step_a:
            assert torch.equal(step_a[key], step_b[key]), key
    torch.manual_seed(124)
    other = make_agent(name, get_preset("smoke"), action_dim=3)
    assert any(not torch.equal(other.state_dict()[k], sd_a[k]) for k in sd_a if sd_a[k].is_floating_point())


# ----- exploration ensemble (models/explore.py) ----------------------------------------------------------------------

def _cluster_posterior(centre: float, B: int = 8, T: int = 6, seed: int = 0):
    """Posterior-shaped sequences: deter near ``centre``; stoch at t + 1 a fixed smooth function of deter at t."""
    from simreal.models.rssm import RSSMState

    g = torch.Generator().manual_seed(seed)
    deter = centre + 0.1 * torch.randn(B, T, 6, generator=g)
    stoch = torch.zeros(B, T, 4)
    stoch[:, 1:] = torch.tanh(3.0 * deter[:, :-1, :4])
    return RSSMState(deter, stoch)


def test_disagreement_is_larger_away_from_the_training_data():
    from simreal.models.explore import Disagreement, ensemble_targets

    torch.manual_seed(0)
    ens = Disagreement(feature_dim=10, target_dim=4, models=5, units=32)
    opt = torch.optim.Adam(ens.parameters(), lr=3e-3)
    is_first = torch.zeros(8, 6, dtype=torch.bool)
    first_loss = None
    for step in range(300):
        loss = ens.loss(*ensemble_targets(_cluster_posterior(0.0, seed=step), torch.zeros(8, 6), is_first, "stoch"))
        first_loss = first_loss if first_loss is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.1 * first_loss
    seen = _cluster_posterior(0.0, seed=999).features()
    unseen = _cluster_posterior(3.0, seed=999).features()
    r_seen, r_unseen = ens.intrinsic_reward(seen).mean(), ens.intrinsic_reward(unseen).mean()
    assert float(r_unseen) > 5.0 * float(r_seen), (float(r_seen), float(r_unseen))
    # the running mean starts at the first batch's mean and normalises it to 1
    normed = ens.intrinsic_reward(seen, update_norm=True)
    torch.testing.assert_close(normed.mean(), torch.tensor(1.0))


def test_disagreement_loss_matches_hand_computation_and_skips_episode_starts():
    from simreal.models.explore import Disagreement, ensemble_targets

    torch.manual_seed(0)
    ens = Disagreement(feature_dim=10, target_dim=4, models=3, units=8)
    post = _cluster_posterior(0.0, B=2, T=5)
    is_first = torch.zeros(2, 5, dtype=torch.bool)
    is_first[1, 3] = True  # the pair (2, 3) of sequence 1 crosses an episode boundary
    post.stoch[1, 3] = 100.0  # an unpredictable target that must not count
    feats = post.features()
    errors = []
    for b in range(2):
        for t in range(4):
            if b == 1 and t == 2:
                continue
            pred = ens(feats[b, t])  # (K, O)
            errors.append((pred - post.stoch[b, t + 1]).square().mean(-1))  # (K,)
    expected = torch.stack(errors).mean(0).sum()
    torch.testing.assert_close(ens.loss(*ensemble_targets(post, torch.zeros(2, 5), is_first, "stoch")), expected)
    assert ens(feats).shape == (3, 2, 5, 4)
    # before any normalisation update the reward is the raw spread: population std over members, mean over dims
    torch.testing.assert_close(ens.intrinsic_reward(feats), ens(feats).std(0, unbiased=False).mean(-1).detach())


def test_reward_ensemble_targets_each_frame_but_episode_starts_and_keeps_reward_units():
    """disagreement_target='reward': s_t -> r_t on every frame but the first of an episode (which has no reward),
    and the bonus is the raw spread in reward units, not divided by its running mean."""
    from simreal.models.explore import Disagreement, ensemble_targets

    torch.manual_seed(0)
    ens = Disagreement(feature_dim=10, target_dim=1, models=3, units=8, normalise=False)
    post = _cluster_posterior(0.0, B=2, T=5)
    reward = torch.rand(2, 5)
    is_first = torch.zeros(2, 5, dtype=torch.bool)
    is_first[:, 0] = True
    is_first[1, 3] = True
    reward[1, 3] = 100.0  # a first frame's reward, which must not count
    feats = post.features()
    errors = [(ens(feats[b, t])[:, 0] - reward[b, t]).square() for b in range(2) for t in range(5)
              if not is_first[b, t]]
    expected = torch.stack(errors).mean(0).sum()
    torch.testing.assert_close(ens.loss(*ensemble_targets(post, reward, is_first, "reward")), expected)
    raw = ens(feats).std(0, unbiased=False).mean(-1).detach()
    torch.testing.assert_close(ens.intrinsic_reward(feats, update_norm=True), raw)
    torch.testing.assert_close(ens.intrinsic_reward(feats), raw)  # the running mean is tracked, not divided by
    assert float(ens.reward_mean) > 0.0
    with pytest.raises(ValueError, match="ensemble target must be 'stoch' or 'reward'"):
        ensemble_targets(post, reward, is_first, "embed")


@pytest.mark.parametrize("target", ["stoch", "reward"])
def test_exploration_bonus_enters_the_imagined_reward_only_when_enabled(target):
    torch.manual_seed(0)
    plain = make_agent("daydreaming", get_preset("smoke"), action_dim=3)
    assert plain.explorer is None and "explore" not in plain.optimizers
    cfg = get_preset("smoke")
    cfg.behavior.intrinsic_scale = 2.0
    cfg.behavior.disagreement_target = target
    torch.manual_seed(0)
    agent = make_agent("daydreaming", cfg, action_dim=3)
    assert agent.explorer.target_dim == (1 if target == "reward" else agent.world_model.rssm.stoch_dim)
    assert agent.explorer.normalise == (target == "stoch")
    post, _ = agent.update_world_model(seq_batch())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.explorer.parameters())
    plain.load_state_dict({k: v for k, v in agent.state_dict().items() if not k.startswith("explorer.")})
    feats = agent.imagine(post.flatten(), 3)["features"].detach()
    with torch.no_grad():
        reward, _, _, _ = agent.imagined_targets(feats)
        reward_plain, _, _, _ = plain.imagined_targets(feats)
        bonus = agent.explorer.intrinsic_reward(feats[1:])
    torch.testing.assert_close(reward, reward_plain + 2.0 * bonus)
    assert float(bonus.min()) > 0.0


def test_intrinsic_grad_lets_the_bonus_reach_the_imagined_features():
    """behavior.intrinsic_grad: the imagined reward's gradient to the features gains intrinsic_scale times the
    spread's gradient (same values as without it); without it the bonus adds nothing to that gradient."""
    torch.manual_seed(0)
    cfg = get_preset("smoke")
    cfg.behavior.actor_grad = "dynamics"
    cfg.behavior.intrinsic_scale = 3.0
    cfg.behavior.disagreement_target = "reward"
    agent = make_agent("daydreaming", cfg, action_dim=3)
    post, _ = agent.update_world_model(seq_batch())
    plain_cfg = copy.deepcopy(cfg)
    plain_cfg.behavior.intrinsic_scale = 0.0
    plain = make_agent("daydreaming", plain_cfg, action_dim=3)
    plain.load_state_dict({k: v for k, v in agent.state_dict().items() if not k.startswith("explorer.")})
    feats = agent.imagine(post.flatten(), 3)["features"].detach()

    def reward_and_grad(model):
        x = feats.clone().requires_grad_(True)
        reward = model.imagined_targets(x)[0]
        return reward.detach(), torch.autograd.grad(reward.sum(), x)[0]

    r_plain, g_plain = reward_and_grad(plain)
    r_nograd, g_nograd = reward_and_grad(agent)
    agent.ac_cfg.intrinsic_grad = True
    r_grad, g_grad = reward_and_grad(agent)
    x = feats[1:].clone().requires_grad_(True)
    (g_spread,) = torch.autograd.grad(agent.explorer.intrinsic_reward(x, grad=True).sum(), x)
    torch.testing.assert_close(r_grad, r_nograd)
    torch.testing.assert_close(g_nograd, g_plain)
    torch.testing.assert_close(g_grad[1:] - g_plain[1:], 3.0 * g_spread)
    assert float(g_spread.abs().sum()) > 0.0
    with pytest.raises(ValueError, match="intrinsic_grad needs actor_grad='dynamics'"):
        dataclasses.replace(cfg.behavior, actor_grad="reinforce", intrinsic_grad=True)


def test_latent_counts_bonus_falls_where_counted_and_stays_full_far_from_the_counted_states():
    from simreal.models.explore import LatentCounts

    torch.manual_seed(0)
    table = LatentCounts(feature_dim=10, bits=16, decay=0.9, dims=4, width=1.0)
    seen = _cluster_posterior(0.0, B=16, T=8, seed=1).features()  # (16, 8, 10)
    far = _cluster_posterior(30.0, seed=2).features()
    torch.testing.assert_close(table.intrinsic_reward(seen), torch.ones(16, 8))  # nothing counted yet
    for _ in range(30):
        table.update(seen)
    # every state of the batch counted 30 times, each earlier count decayed: n >= sum_k 0.9^k over 30 batches
    n_min = sum(0.9 ** k for k in range(30))
    assert float(table.counts.sum()) == pytest.approx(16 * 8 * n_min, rel=1e-5)
    cells = table.cells(seen)
    assert cells.shape == (16, 8, 1)  # one table
    torch.testing.assert_close(table.intrinsic_reward(seen), (1.0 + table.counts[cells[..., 0]]).rsqrt())
    assert float(table.intrinsic_reward(seen).max()) <= (1.0 + n_min) ** -0.5 + 1e-6
    # far from every counted state (300 stds along most projections): cells never counted, the full bonus
    assert float(table.intrinsic_reward(far).min()) == 1.0
    assert int(table.occupied_cells()) == int(torch.unique(cells).numel())
    # a state between the cluster and the far one (in bins of its own) earns more than the counted ones
    mid = _cluster_posterior(1.0, seed=3).features()
    assert float(table.intrinsic_reward(mid).mean()) > float(table.intrinsic_reward(seen).mean())


@settings(max_examples=25, deadline=None)
@given(n_batches=st.integers(1, 6), decay=st.floats(0.5, 1.0), bits=st.integers(1, 12),
       width=st.floats(0.1, 4.0), tables=st.integers(1, 3))
def test_latent_counts_mass_is_the_decayed_number_of_states_counted(n_batches, decay, bits, width, tables):
    """Property: after batches of sizes N_1..N_k each of the ``tables`` tables holds sum_j N_j * decay^(k - j)
    counts in all, every index is inside its own table, and the same state always lands in the same cells."""
    from simreal.models.explore import LatentCounts

    torch.manual_seed(0)
    table = LatentCounts(feature_dim=5, bits=bits, decay=decay, dims=3, width=width, tables=tables)
    sizes = [3 + 2 * j for j in range(n_batches)]
    for size in sizes:
        table.update(torch.randn(size, 5) * 4.0)
    expected = sum(size * decay ** (n_batches - 1 - j) for j, size in enumerate(sizes))
    per_table = table.counts.reshape(tables, 2 ** bits).sum(1)
    torch.testing.assert_close(per_table, torch.full((tables,), float(expected)), rtol=1e-5, atol=0.0)
    probe = torch.randn(50, 5) * 10.0
    cells = table.cells(probe)
    assert cells.shape == (50, tables)
    low = torch.arange(tables) * 2 ** bits
    assert bool(((cells >= low) & (cells < low + 2 ** bits)).all())
    torch.testing.assert_close(table.cells(probe.clone()), cells)


def test_latent_counts_ensemble_is_the_mean_of_its_tables_counted_alone():
    """Cross-check: an LSH ensemble of 3 tables counts, and rewards, exactly as 3 single tables given its
    projections and hash multipliers one block each; its bonus is the mean of theirs, and one table draws the
    projection an ensemble's first table draws (same seed)."""
    from simreal.models.explore import LatentCounts

    torch.manual_seed(0)
    ensemble = LatentCounts(feature_dim=10, bits=8, decay=0.9, dims=4, width=0.5, tables=3)
    singles = []
    for k in range(3):
        single = LatentCounts(feature_dim=10, bits=8, decay=0.9, dims=4, width=0.5)
        single.projection.copy_(ensemble.projection[:, 4 * k:4 * (k + 1)])
        single.multipliers.copy_(ensemble.multipliers[4 * k:4 * (k + 1)])
        singles.append(single)
    for j in range(5):
        batch = _cluster_posterior(0.3 * j, B=8, T=4, seed=10 + j).features()
        for table in (ensemble, *singles):
            table.update(batch)
    for k, single in enumerate(singles):
        torch.testing.assert_close(ensemble.counts[k * 256:(k + 1) * 256], single.counts)
    probe = torch.cat([_cluster_posterior(0.6, B=8, T=4, seed=20).features(),
                       _cluster_posterior(5.0, B=8, T=4, seed=21).features()])
    bonus = ensemble.intrinsic_reward(probe)
    assert bonus.shape == probe.shape[:-1]
    torch.testing.assert_close(bonus, torch.stack([s.intrinsic_reward(probe) for s in singles]).mean(0))
    assert len(torch.unique(bonus)) > 1  # the probe is not all in never-counted cells
    assert int(ensemble.occupied_cells()) == sum(int(s.occupied_cells()) for s in singles)
    torch.manual_seed(0)
    alone = LatentCounts(feature_dim=10, bits=8, decay=0.9, dims=4, width=0.5)
    torch.testing.assert_close(alone.projection, ensemble.projection[:, :4])
    torch.testing.assert_close(alone.multipliers, ensemble.multipliers[:4])
    assert not torch.equal(ensemble.projection[:, 4:8], ensemble.projection[:, :4])  # each table its own draw
    with pytest.raises(ValueError, match="needs tables >= 1"):
        LatentCounts(feature_dim=10, bits=8, decay=0.9, tables=0)


@pytest.mark.parametrize("tables", [1, 2])
def test_count_bonus_enters_the_imagined_reward_only_when_enabled_and_survives_a_checkpoint(tmp_path, tables):
    torch.manual_seed(0)
    plain = make_agent("daydreaming", get_preset("smoke"), action_dim=3)
    assert plain.counter is None
    cfg = get_preset("smoke")
    cfg.behavior.count_scale = 0.5
    cfg.behavior.count_bits = 10
    cfg.behavior.count_tables = tables
    torch.manual_seed(0)
    agent = make_agent("daydreaming", cfg, action_dim=3)
    assert agent.counter.tables == tables
    post, metrics = agent.update_world_model(seq_batch())
    assert int(agent.counter.updates) == 1
    assert int(metrics["explore/count_cells"]) == int(agent.counter.occupied_cells()) > 0
    assert float(agent.counter.counts.sum()) == pytest.approx(tables * post.deter.shape[0] * post.deter.shape[1])
    plain.load_state_dict({k: v for k, v in agent.state_dict().items() if not k.startswith("counter.")})
    feats = agent.imagine(post.flatten(), 3)["features"].detach()
    with torch.no_grad():
        reward = agent.imagined_targets(feats)[0]
        reward_plain = plain.imagined_targets(feats)[0]
        bonus = agent.counter.intrinsic_reward(feats[1:])
    torch.testing.assert_close(reward, reward_plain + 0.5 * bonus)
    assert 0.0 < float(bonus.min()) and float(bonus.max()) <= 1.0
    # the table is part of the agent's state: a checkpoint round trip keeps its counts and its hash
    path = tmp_path / "agent.pt"
    torch.save(agent.state_dict(), path)
    torch.manual_seed(123)  # another projection, were it not loaded
    clone = make_agent("daydreaming", cfg, action_dim=3)
    clone.load_state_dict(torch.load(path))
    torch.testing.assert_close(clone.counter.intrinsic_reward(feats[1:]), bonus)
    with pytest.raises(ValueError, match="count_bits must be in"):
        dataclasses.replace(cfg.behavior, count_bits=30)
    with pytest.raises(ValueError, match="count_decay must be in"):
        dataclasses.replace(cfg.behavior, count_decay=0.0)
    with pytest.raises(ValueError, match="BehaviorConfig.count_tables must be > 0"):
        dataclasses.replace(cfg.behavior, count_tables=0)


_WM_DEFAULTS = config_mod.WorldModelConfig()
TWOHOT_BINS = torch.linspace(_WM_DEFAULTS.reward_bins_low, _WM_DEFAULTS.reward_bins_high, _WM_DEFAULTS.reward_bins)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-0.5, 1.5, allow_nan=False), min_size=1, max_size=16))
def test_twohot_encoding_round_trips_through_the_bins(values):
    """twohot_encode: non-negative weights on at most two neighbouring bins, summing to 1, whose mean over the bins
    is the value itself (clipped to the bins' range)."""
    v = torch.tensor(values, dtype=torch.float32)
    enc = losses.twohot_encode(v, TWOHOT_BINS)
    assert enc.shape == (len(values), len(TWOHOT_BINS)) and bool((enc >= 0).all())
    torch.testing.assert_close(enc.sum(-1), torch.ones(len(values)))
    torch.testing.assert_close(enc @ TWOHOT_BINS, v.clamp(float(TWOHOT_BINS[0]), float(TWOHOT_BINS[-1])), rtol=0,
                               atol=1e-5)
    for row in enc:
        nz = torch.nonzero(row > 1e-7).flatten()
        assert len(nz) <= 2 and (len(nz) < 2 or int(nz[1] - nz[0]) == 1), row


def test_twohot_log_prob_is_the_cross_entropy_of_the_encoding_and_peaks_at_it():
    reward = torch.tensor([[0.77, 1.0, -0.1]])
    target = losses.twohot_encode(reward, TWOHOT_BINS)
    logits = torch.randn(1, 3, len(TWOHOT_BINS))
    expected = (target * torch.log_softmax(logits, -1)).sum(-1)
    torch.testing.assert_close(losses.reward_log_prob_twohot(logits, reward, TWOHOT_BINS), expected)
    # the head whose softmax is the encoding scores higher than any other
    matched = losses.reward_log_prob_twohot(torch.log(target + 1e-9), reward, TWOHOT_BINS)
    assert bool((matched > expected).all())
    torch.testing.assert_close(losses.twohot_mean(torch.log(target + 1e-9), TWOHOT_BINS), reward, rtol=0, atol=1e-6)


def _fit_reward_head(dist: str, steps: int, high_weight: float = 1.0) -> tuple[float, float]:
    """A reward MLP fitted by Adam to 4,096 feature vectors whose rewards sit at 0.77 +- 0.01 except a rare 1% at 1.0
    (marked by one feature), as eq. (11)'s step at the 7 mm radius is rare in a replay; the mean prediction on the
    rare and on the common frames. ``high_weight`` weights the rare frames' log-likelihood (reward_frame_weights)."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(4096, 16, generator=g)
    rare = x[:, 1] > 2.33
    reward = torch.where(rare, torch.tensor(1.0), 0.77 + 0.01 * torch.tanh(x[:, 0]))
    torch.manual_seed(0)
    head = mlp(16, len(TWOHOT_BINS) if dist == "twohot" else 1, 64, 2)
    if dist == "twohot":
        torch.nn.init.zeros_(head[-1].weight)
        torch.nn.init.zeros_(head[-1].bias)
    opt = torch.optim.Adam(head.parameters(), 1e-3)
    for _ in range(steps):
        idx = torch.randint(0, 4096, (256,), generator=g)
        out = head(x[idx])
        if dist == "twohot":
            logp = losses.reward_log_prob_twohot(out, reward[idx], TWOHOT_BINS)
        else:
            logp = losses.reward_log_prob(out.squeeze(-1), reward[idx])
        logp = logp * losses.reward_frame_weights(reward[idx], 0.9, high_weight)
        opt.zero_grad()
        (-logp.mean()).backward()
        opt.step()
    with torch.no_grad():
        out = head(x)
        mean = losses.twohot_mean(out, TWOHOT_BINS) if dist == "twohot" else out.squeeze(-1)
    return float(mean[rare].mean()), float(mean[~rare].mean())


def test_twohot_reward_head_learns_a_rare_step_the_gaussian_head_blurs():
    """The case for world_model.reward_dist='twohot': on the same data and steps the two-hot head puts the rare
    frames near their reward 1, where the unit-variance Gaussian's (whose miss costs 0.026 nats) still blurs them
    toward the common 0.77; both are right on the common frames."""
    rare_mse, common_mse = _fit_reward_head("mse", 1500)
    rare_twohot, common_twohot = _fit_reward_head("twohot", 1500)
    assert abs(common_mse - 0.77) < 0.01 and abs(common_twohot - 0.77) < 0.01
    assert rare_twohot > 0.95 > 0.9 > rare_mse, (rare_twohot, rare_mse)


def test_reward_frame_weights_weight_the_frames_from_the_threshold_alone():
    reward = torch.tensor([[0.77, 1.0, -0.1], [0.9, 0.8999, 1.2]])
    torch.testing.assert_close(losses.reward_frame_weights(reward, 0.9, 10.0),
                               torch.tensor([[1.0, 10.0, 1.0], [10.0, 1.0, 10.0]]))
    torch.testing.assert_close(losses.reward_frame_weights(reward, 0.9, 1.0), torch.ones_like(reward))


def test_a_heavier_loss_on_the_rare_frames_lifts_the_gaussian_head_toward_them():
    """world_model.reward_high_weight: on the data and steps where the Gaussian head blurs the rare step (the test
    above), weighting the rare frames' log-likelihood 10x moves the head's mean there toward their reward 1, with the
    common frames still right."""
    rare_plain, _ = _fit_reward_head("mse", 1500)
    rare_weighted, common_weighted = _fit_reward_head("mse", 1500, high_weight=10.0)
    assert abs(common_weighted - 0.77) < 0.01
    assert rare_weighted > rare_plain + 0.05, (rare_weighted, rare_plain)


@pytest.mark.parametrize("reward_dist", ["mse", "twohot"])
def test_reward_high_weight_adds_the_high_frames_log_likelihood_to_the_world_model_loss(reward_dist):
    """The world-model loss with reward_high_weight=w is the default loss less (w - 1) times the batch mean of the high
    frames' reward log-likelihood (the other terms untouched), for either head; the logged reward NLL stays unweighted;
    a negative weight or a non-finite threshold is refused by name."""
    cfg = config_mod.apply_overrides(get_preset("smoke"), [f"world_model.reward_dist={reward_dist}"])
    torch.manual_seed(0)
    wm = make_agent("daydreaming", cfg, action_dim=3).world_model
    batch = seq_batch()  # rewards 0 ... 1 over T; only the last frame reaches 0.9
    views = wm.views(batch["image"])
    torch.manual_seed(1)  # the same posterior samples in both calls
    loss_plain, post, metrics_plain = wm.loss_from_views(batch, *views)
    wm.cfg = dataclasses.replace(wm.cfg, reward_high_weight=10.0)
    torch.manual_seed(1)
    loss_weighted, _, metrics_weighted = wm.loss_from_views(batch, *views)
    out = wm.reward_head(post.features())
    if reward_dist == "twohot":
        logp = losses.reward_log_prob_twohot(out, batch["reward"], wm.reward_bin_values)
    else:
        logp = losses.reward_log_prob(out.squeeze(-1), batch["reward"])
    high = (batch["reward"] >= 0.9).float()
    assert 0 < float(high.sum()) < high.numel()
    expected = loss_plain - 9.0 * (logp * high).mean()
    torch.testing.assert_close(loss_weighted, expected, rtol=1e-5, atol=1e-5)
    assert abs(float((loss_weighted - loss_plain).detach())) > 1e-3
    assert float(metrics_weighted["wm/reward_nll"]) == float(metrics_plain["wm/reward_nll"])
    for bad, message in (("world_model.reward_high_weight=-1", "reward_high_weight must be >= 0"),
                         ("world_model.reward_high_threshold=nan", "reward_high_threshold must be finite")):
        with pytest.raises(ValueError, match=message):
            config_mod.apply_overrides(cfg, [bad])


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_twohot_reward_head_trains_in_the_world_model_and_survives_a_checkpoint(tmp_path, precision):
    """world_model.reward_dist='twohot': a K-logit head, uniform at the start (its mean the bins' midpoint), the bins
    out of the state dict (a default agent's state dict is unchanged), trained by the world-model loss toward the
    batch's rewards, its mean float32 under bf16, and a checkpoint round trip gives the same imagined rewards."""
    cfg = get_preset("smoke")
    cfg.world_model.precision = precision
    cfg.world_model.lr = 1e-3  # 30 updates at the presets' 1e-4 move a zero-initialised head's CE by ~0.01 nats
    cfg = config_mod.apply_overrides(cfg, ["world_model.reward_dist=twohot", "world_model.reward_bins=29"])
    torch.manual_seed(0)
    agent = make_agent("daydreaming", cfg, action_dim=3)
    plain = make_agent("daydreaming", get_preset("smoke"), action_dim=3)
    wm = agent.world_model
    assert wm.reward_head[-1].out_features == 29 and plain.world_model.reward_head[-1].out_features == 1
    assert not any("reward_bin" in k for k in list(agent.state_dict()) + list(plain.state_dict()))
    batch = seq_batch()
    _, post, metrics = wm.loss(batch)
    feats = post.features().detach()
    reward0, _ = wm.heads(feats)
    torch.testing.assert_close(reward0, torch.full_like(reward0, 0.5))  # the midpoint of [-0.2, 1.2]
    nll0 = float(metrics["wm/reward_nll"])
    assert nll0 == pytest.approx(math.log(29), rel=1e-5)  # uniform over 29 bins
    for _ in range(30):
        metrics = agent.update_world_model(batch)[1]
    assert float(metrics["wm/reward_nll"]) < nll0 - 0.1
    assert float(metrics["wm/reward_mse"]) < float(((0.5 - batch["reward"]) ** 2).mean())
    post = wm.loss(batch)[1].detach()
    feats = agent.imagine(post.flatten(), 3)["features"].detach()
    with torch.no_grad():
        reward = agent.imagined_targets(feats)[0]
        with torch.autocast("cpu", torch.bfloat16, enabled=precision == "bfloat16"):
            reward_autocast = wm.heads(feats[1:])[0]
    assert reward_autocast.dtype == torch.float32  # the mean over the bins stays float32 under bf16 autocast
    torch.testing.assert_close(reward_autocast, reward, rtol=0, atol=0.02 if precision == "bfloat16" else 1e-6)
    assert float(reward.min()) >= -0.2 and float(reward.max()) <= 1.2
    path = tmp_path / "agent.pt"
    torch.save(agent.state_dict(), path)
    clone = make_agent("daydreaming", cfg, action_dim=3)
    clone.load_state_dict(torch.load(path))
    with torch.no_grad():
        torch.testing.assert_close(clone.imagined_targets(feats)[0], reward)
    with pytest.raises(ValueError, match="reward_dist must be 'mse' or 'twohot'"):
        config_mod.apply_overrides(cfg, ["world_model.reward_dist=symlog"])
    with pytest.raises(ValueError, match="reward_bins must be >= 2"):
        config_mod.apply_overrides(cfg, ["world_model.reward_bins=1"])
    with pytest.raises(ValueError, match="reward_bins_low must be finite and below reward_bins_high"):
        config_mod.apply_overrides(cfg, ["world_model.reward_bins_low=1.5"])


def test_reward_offset_adds_a_constant_to_every_imagined_reward_and_shifts_the_lambda_returns():
    """behavior.reward_offset = c: the same agent's imagined rewards are the plain ones + c at every step, and the
    lambda-returns rise by c times the discounted sum of the steps to come (checked through eq. (8) itself);
    a non-finite offset is refused in one line."""
    torch.manual_seed(0)
    plain = make_agent("daydreaming", get_preset("smoke"), action_dim=3)
    cfg = get_preset("smoke")
    cfg.behavior.reward_offset = 0.25
    offset = make_agent("daydreaming", cfg, action_dim=3)
    post, _ = plain.update_world_model(seq_batch())
    offset.load_state_dict(plain.state_dict())  # the same trained weights: only the offset differs
    feats = plain.imagine(post.flatten(), 4)["features"].detach()
    with torch.no_grad():
        r0, v0, t0, w0 = plain.imagined_targets(feats)
        r1, v1, t1, w1 = offset.imagined_targets(feats)
    torch.testing.assert_close(r1, r0 + 0.25)
    torch.testing.assert_close(v1, v0)
    torch.testing.assert_close(w1, w0)
    with torch.no_grad():
        _, cont_logit = plain.world_model.heads(feats[1:])
    cont = torch.sigmoid(cont_logit) if cont_logit is not None else torch.ones_like(r0)
    # eq. (8) is linear in the rewards and values: the returns move by those of the offset alone, bootstrapped on 0
    shift = losses.lambda_return(torch.full_like(r0, 0.25), torch.zeros_like(v0), cfg.behavior.discount * cont,
                                 cfg.behavior.lambda_)
    # more than one step's offset where steps are to come (their offsets count too); the last step's alone
    assert float(shift[:-1].min()) > 0.25 and torch.allclose(shift[-1], torch.full_like(shift[-1], 0.25))
    torch.testing.assert_close(t1 - t0, shift)
    with pytest.raises(ValueError, match="BehaviorConfig.reward_offset must be a finite number"):
        dataclasses.replace(cfg.behavior, reward_offset=float("nan"))


# ----- save / load ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", AGENTS)
def test_save_load_round_trip(name, tmp_path):
    torch.manual_seed(0)
    agent = make_agent(name, get_preset("smoke"), action_dim=2)
    batch = batch_for(name)
    batch["action"] = batch["action"][..., :2].contiguous()
    agent.update(batch)
    path = tmp_path / "agent.pt"
    torch.save({"model": agent.state_dict(), "optim": agent.optimizer_state()}, path)
    torch.manual_seed(99)
    clone = make_agent(name, get_preset("smoke"), action_dim=2)
    data = torch.load(path, weights_only=True)
    clone.load_state_dict(data["model"])
    clone.load_optimizer_state(data["optim"])
    for (n, a), (_, b) in zip(agent.state_dict().items(), clone.state_dict().items()):
        assert torch.equal(a, b), n
    obs = {"image": batch["image"].reshape(-1, 64, 64, 3)[:3].contiguous()}
    first = torch.ones(3, dtype=torch.bool)
    act_a, _ = agent.act(obs, first, None, explore=False)
    act_b, _ = clone.act(obs, first, None, explore=False)
    if name != "drqv2":  # the posterior sample is stochastic; same seed, same action
        torch.manual_seed(7)
        act_a, _ = agent.act(obs, first, None, explore=False)
        torch.manual_seed(7)
        act_b, _ = clone.act(obs, first, None, explore=False)
    torch.testing.assert_close(act_a, act_b)
    assert act_a.shape == (3, 2) and act_a.abs().max() <= 1.0
    # the optimizers continue identically
    torch.manual_seed(3)
    agent.update(batch)
    torch.manual_seed(3)
    clone.update(batch)
    for (n, a), (_, b) in zip(agent.state_dict().items(), clone.state_dict().items()):
        assert torch.equal(a, b), n


# ----- replay --------------------------------------------------------------------------------------------------------

def make_episode(steps: int, action_dim: int = 3, terminal: bool = False, value: int = 0) -> dict[str, np.ndarray]:
    n = steps + 1
    action = np.random.default_rng(value).uniform(-1, 1, (n, action_dim)).astype(np.float32)
    action[0] = 0
    reward = np.arange(n, dtype=np.float32) / 10
    reward[0] = 0
    is_first, is_last, is_terminal = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    is_first[0] = is_last[-1] = True
    is_terminal[-1] = terminal
    image = np.full((n, 64, 64, 3), value % 256, np.uint8)
    image[:, 0, 0, 0] = np.arange(n) % 256  # frame index visible in the pixel
    return {"image": image, "action": action, "reward": reward, "is_first": is_first, "is_last": is_last,
            "is_terminal": is_terminal}


def test_replay_capacity_evicts_oldest_episodes():
    replay = Replay(capacity_steps=25, seed=0)
    for i in range(4):
        replay.add_episode(make_episode(9, value=i))  # 10 frames each
    assert replay.num_steps == 20 and replay.num_episodes == 2
    assert replay.episode_ids == [2, 3]
    assert [int(ep["image"][0, 1, 1, 0]) for ep in replay.iter_episodes()] == [2, 3]  # the kept ones, oldest first


def test_replay_sequences_cross_episodes_with_is_first():
    replay = Replay(capacity_steps=1000, seed=0)
    replay.add_episode(make_episode(2, value=1))  # 3 frames: shorter than the sequence
    replay.add_episode(make_episode(6, value=2))
    batch = replay.sample_sequences(batch=64, seq_len=5)
    assert batch["image"].shape == (64, 5, 64, 64, 3) and batch["action"].shape == (64, 5, 3)
    assert batch["is_first"].shape == (64, 5) and batch["image"].dtype == np.uint8
    for b in range(64):
        for t in range(5):
            frame_index = batch["image"][b, t, 0, 0, 0]
            assert batch["is_first"][b, t] == (frame_index == 0)
    assert batch["is_first"][:, 1:].any(), "no window crossed the boundary"


def test_replay_nstep_transitions_match_hand_computation():
    replay = Replay(capacity_steps=1000, seed=1)
    ep = make_episode(4, terminal=True, value=5)
    replay.add_episode(ep)
    out = replay.sample_nstep(batch=200, n_step=3, discount=0.5)
    for i in range(200):
        t = int(out["image"][i, 0, 0, 0])
        m = min(3, 4 - t)
        assert int(out["next_image"][i, 0, 0, 0]) == t + m
        expected = sum(0.5**j * ep["reward"][t + 1 + j] for j in range(m))
        assert out["reward"][i] == pytest.approx(expected)
        assert out["discount"][i] == pytest.approx(0.0 if t + m == 4 else 0.5**m)
        np.testing.assert_array_equal(out["action"][i], ep["action"][t + 1])
    assert 4 not in set(out["image"][:, 0, 0, 0].tolist())  # the last frame starts no transition


def test_replay_reward_priority_oversamples_the_rare_high_reward_frames():
    """One 9-frame episode holds the single highest reward among 20 long low-reward ones (~800 frames): uniform
    windows of 8 cover it ~1% of the time, prioritised rows always, and the rest of the batch stays uniform."""
    replay = Replay(capacity_steps=10_000, seed=0)
    for i in range(20):
        low = make_episode(39, value=i)
        low["reward"][1:] = 0.1
        replay.add_episode(low)
        if i == 10:
            peak = make_episode(8, value=99)
            peak["reward"][1:] = 0.1
            peak["reward"][5] = 1.0
            replay.add_episode(peak)
    covers = lambda out: (out["reward"] == 1.0).any(axis=1)  # noqa: E731
    uniform = covers(replay.sample_sequences(400, 8))
    mixed = covers(replay.sample_sequences(400, 8, reward_priority=0.25, priority_quantile=1.0))
    assert uniform.mean() < 0.05, uniform.mean()
    assert mixed[:100].all() and mixed[100:].mean() < 0.05, mixed[100:].mean()
    assert np.array_equal(replay.high_reward_frames(1.0), [11 * 40 + 5])  # the peak: after episodes 0-10


def test_replay_save_load_round_trip(tmp_path):
    replay = Replay(capacity_steps=30, seed=3)
    for i in range(4):
        replay.add_episode(make_episode(9, value=i))
    manifest = replay.save(tmp_path)
    Replay.prune(tmp_path, manifest["episode_ids"])
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == [f"ep_{i:08d}.npz" for i in manifest["episode_ids"]]
    loaded = Replay.load(tmp_path, manifest)
    assert loaded.num_steps == replay.num_steps and loaded.episode_ids == replay.episode_ids
    a, b = replay.sample_sequences(4, 6), loaded.sample_sequences(4, 6)  # same sampler state
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    (tmp_path / f"ep_{manifest['episode_ids'][0]:08d}.npz").unlink()
    with pytest.raises(FileNotFoundError, match="ep_"):
        Replay.load(tmp_path, manifest)


def test_replay_ingests_dataset_episodes_and_validates():
    replay = Replay(capacity_steps=1000)
    ep = make_episode(5)
    dataset_ep = {KEY_IMAGE: ep["image"], **{k: v for k, v in ep.items() if k != "image"}, "observation.state": np.zeros((6, 10))}
    assert replay.ingest([dataset_ep, ep]) == 2 and replay.num_steps == 12
    bad = dict(ep)
    bad["reward"] = ep["reward"][:-1]
    with pytest.raises(ValueError, match="'reward' has 5 frames"):
        validate_episode(bad)
    bad = dict(ep)
    bad["is_first"] = np.zeros(6, bool)
    with pytest.raises(ValueError, match="is_first"):
        validate_episode(bad)


# ----- configs -------------------------------------------------------------------------------------------------------

def test_paper_preset_is_exactly_the_paper():
    cfg = get_preset("paper")
    assert (cfg.loop.seq_len, cfg.behavior.imag_horizon, cfg.loop.batch_size) == (32, 15, 32)
    assert (cfg.world_model.kl_scale, cfg.behavior.discount, cfg.behavior.lambda_) == (1.0, 0.99, 0.95)
    assert cfg.world_model.lr == cfg.behavior.actor_lr == cfg.behavior.critic_lr == 1e-4
    assert (cfg.loop.prefill_episodes, cfg.loop.pretrain_updates, cfg.loop.updates_per_episode) == (30, 2000, 200)
    assert (cfg.loop.eval_every_episodes, cfg.loop.eval_episodes) == (5, 3)
    assert (cfg.world_model.stoch_groups, cfg.world_model.stoch_classes) == (32, 32)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="deter_dim"):
        config_mod.WorldModelConfig(deter_dim=0)
    with pytest.raises(ValueError, match="discount"):
        config_mod.BehaviorConfig(discount=1.5)
    with pytest.raises(ValueError, match="max_episode_steps"):
        config_mod.LoopConfig(max_episode_steps=0)
    with pytest.raises(ValueError, match="preset"):
        get_preset("huge")
    cfg = get_preset("cpu")
    assert config_mod.Config.from_dict(cfg.to_dict()) == cfg
    tuned = config_mod.apply_overrides(cfg, ["world_model.reward_loss_scale=10", "loop.max_episode_steps=50",
                                             "behavior.actor_grad=reinforce", "world_model.predict_continue=false"])
    assert (tuned.world_model.reward_loss_scale, tuned.loop.max_episode_steps, tuned.behavior.actor_grad,
            tuned.world_model.predict_continue) == (10.0, 50, "reinforce", False)
    assert cfg.world_model.reward_loss_scale == 1.0  # the input config is not changed
    for bad, message in (("world_model.reward_loss_scale=abc", "expected a float"), ("foo.x=1", "unknown section"),
                         ("loop.nope=2", "no field 'nope'"), ("loop", "section.field=value"),
                         ("loop.batch_size=-1", "batch_size must be > 0"),
                         ("behavior.actor_grad=sideways", "actor_grad"),
                         ("behavior.intrinsic_scale=-0.1", "intrinsic_scale must be >= 0"),
                         ("behavior.disagreement_target=embed", "disagreement_target must be 'stoch' or 'reward'"),
                         ("behavior.disagreement_models=1", "disagreement_models must be >= 2"),
                         ("behavior.disagreement_units=0", "disagreement_units must be > 0"),
                         ("loop.replay_reward_priority=1.5", "replay_reward_priority must be in \\[0, 1\\]"),
                         ("loop.replay_priority_quantile=-0.1", "replay_priority_quantile must be in \\[0, 1\\]")):
        with pytest.raises(ValueError, match=message):
            config_mod.apply_overrides(cfg, [bad])
    bad = cfg.to_dict()
    bad["loop"]["batchsize"] = 3
    with pytest.raises(ValueError, match="batchsize"):
        config_mod.Config.from_dict(bad)


def test_every_config_field_has_a_docstring():
    tree = ast.parse(inspect.getsource(config_mod))
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name.endswith("Config"):
            body = node.body
            for i, stmt in enumerate(body):
                if isinstance(stmt, ast.AnnAssign):
                    nxt = body[i + 1] if i + 1 < len(body) else None
                    assert isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) \
                        and isinstance(nxt.value.value, str) and len(nxt.value.value) > 10, \
                        f"{node.name}.{stmt.target.id} has no docstring"


@pytest.mark.parametrize("preset", ["smoke", "cpu", "paper"])
def test_every_preset_builds_every_agent(preset):
    cfg = get_preset(preset)
    for name in AGENTS:
        agent = make_agent(name, copy.deepcopy(cfg), action_dim=3)
        assert sum(p.numel() for p in agent.parameters()) > 0
    assert dataclasses.asdict(cfg)["preset"] == preset


# ----- properties ------------------------------------------------------------------------------------------------------

@settings(max_examples=40, deadline=None)
@given(lengths=st.lists(st.integers(1, 12), min_size=1, max_size=5), seq_len=st.integers(1, 8),
       batch=st.integers(1, 6), action_dim=st.sampled_from([2, 3]), capacity=st.integers(10, 60),
       priority=st.sampled_from([0.0, 0.5, 1.0]), quantile=st.sampled_from([0.5, 0.9, 1.0]))
def test_replay_sampling_properties(lengths, seq_len, batch, action_dim, capacity, priority, quantile):
    replay = Replay(capacity_steps=capacity, seed=0)
    for i, n in enumerate(lengths):
        replay.add_episode(make_episode(n, action_dim=action_dim, terminal=i % 2 == 0, value=i))
    assert replay.num_steps <= capacity or replay.num_episodes == 1
    assert replay.num_steps == sum(n + 1 for n in lengths[len(lengths) - replay.num_episodes:])
    if replay.num_steps < seq_len:
        with pytest.raises(ValueError, match="seq_len"):
            replay.sample_sequences(batch, seq_len)
        return
    out = replay.sample_sequences(batch, seq_len, priority, quantile)
    assert out["image"].shape == (batch, seq_len, 64, 64, 3) and out["action"].shape == (batch, seq_len, action_dim)
    # the prioritised rows (the first ones) each hold a frame at or above the quantile of the stored rewards
    stored = np.concatenate([ep["reward"] for ep in replay.iter_episodes()])
    num_high = round(batch * priority)
    assert (out["reward"][:num_high].max(axis=1) >= np.quantile(stored, quantile)).all()
    for key in ("reward", "is_first", "is_last", "is_terminal"):
        assert out[key].shape == (batch, seq_len)
    # every frame after an is_last frame in a window starts a new episode
    after_last = out["is_last"][:, :-1]
    assert (out["is_first"][:, 1:][after_last]).all()
    # actions and rewards are zero exactly on is_first frames (frame convention)
    assert (out["reward"][out["is_first"]] == 0).all() and (out["action"][out["is_first"]] == 0).all()
    n_out = replay.sample_nstep(batch, n_step=3, discount=0.9)
    assert ((n_out["discount"] >= 0) & (n_out["discount"] <= 0.9 + 1e-6)).all()


@settings(max_examples=25, deadline=None)
@given(H=st.integers(1, 6), N=st.integers(1, 4), lam=st.floats(0.0, 1.0), seed=st.integers(0, 1000))
def test_lambda_return_limits(H, N, lam, seed):
    g = torch.Generator().manual_seed(seed)
    reward, value = torch.randn(H, N, generator=g), torch.randn(H + 1, N, generator=g)
    discount = torch.rand(H, N, generator=g)
    out = losses.lambda_return(reward, value, discount, lam)
    assert out.shape == (H, N) and torch.isfinite(out).all()
    # lambda = 0: one-step TD targets; lambda = 1: the discounted Monte-Carlo return bootstrapped at s_H
    td = losses.lambda_return(reward, value, discount, 0.0)
    torch.testing.assert_close(td, reward + discount * value[1:])
    mc = losses.lambda_return(reward, value, discount, 1.0)
    expected_last = value[-1]
    for tau in reversed(range(H)):
        expected_last = reward[tau] + discount[tau] * expected_last
        torch.testing.assert_close(mc[tau], expected_last)


_FAULTS_SCRIPT = """
import resource, sys
import torch
from simreal.models.cpu_memory import retain_freed_memory
retained = retain_freed_memory() if sys.argv[1] == "retain" else False

def faults_of_one_cycle():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = torch.empty(16 * 2**20)  # 64 MiB: glibc would mmap it
    x.fill_(1.0)
    del x
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

for _ in range(5):  # warm-up: the first allocations fault their pages in either way (glibc may place the
    faults_of_one_cycle()  # second one at a new address before it settles on reusing freed chunks)
print(retained, min(faults_of_one_cycle() for _ in range(5)))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's; elsewhere it is a no-op")
def test_retain_freed_memory_stops_large_tensors_page_faulting_again():
    """After warm-up a freed 64 MiB tensor's pages are reused by the next one (16,384 4-KiB pages faulted without the
    setting, every time)."""
    def run(mode: str) -> tuple[str, int]:
        out = subprocess.run([sys.executable, "-c", _FAULTS_SCRIPT, mode], capture_output=True, text=True, check=True)
        retained, faults = out.stdout.split()
        return retained, int(faults)

    default_retained, default_faults = run("default")
    retained, faults = run("retain")
    assert default_retained == "False" and retained == "True"
    assert default_faults > 8_000, default_faults  # the page faults the setting removes are there without it
    assert faults < 500, faults


def test_cpu_steal_parses_proc_stat_and_laps_its_share(tmp_path):
    """cpu_steal: steal over the sum of the first 8 counters (guest, already inside user, is not added), per lap;
    a malformed first line is one error naming /proc/stat; no file (not Linux) gives None."""
    from simreal.models.cpu_steal import StealMeter, parse_cpu_times, read_cpu_times

    def stat(user, idle, steal, guest=7):
        return f"cpu  {user} 0 5 {idle} 0 0 0 {steal} {guest} 0\ncpu0 1 2 3 4 5 6 7 8 9 10\nintr 1\n"

    assert parse_cpu_times(stat(100, 880, 10)) == (10, 995)
    path = tmp_path / "stat"
    path.write_text(stat(100, 880, 10))
    meter = StealMeter(path)
    path.write_text(stat(100 + 150, 880 + 30, 10 + 20))  # 200 more ticks, 20 of them stolen
    assert meter.lap() == pytest.approx(0.1)
    assert meter.lap() == 0.0  # no ticks since the last lap
    for bad in ("intr 1 2 3\n", "cpu 1 2 3\n", "cpu 1 2 x 4 5 6 7 8\n"):
        with pytest.raises(ValueError, match="/proc/stat: expected a first line 'cpu user"):
            parse_cpu_times(bad)
    assert read_cpu_times(tmp_path / "absent") is None and StealMeter(tmp_path / "absent").lap() is None
    if sys.platform.startswith("linux"):  # the real file parses, and its steal is part of its total
        steal, total = read_cpu_times()
        assert 0 <= steal <= total and total > 0


# ----- torch.compile -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, precision", [("daydreaming", "float32"), ("dreamerv2", "float32"),
                                             ("daydreaming", "bfloat16")])
def test_compiled_update_matches_the_eager_update(name, precision):
    """simreal train --compile: with eager random draws the compiled update computes the eager update's losses and
    gradients (the real inductor, C++ kernels built with g++), and a second update still agrees. Under bf16 autocast
    inductor rounds to bf16 only where it stores a tensor, eager after every op: they agree to bf16 rounding."""
    tol = {"rtol": 1e-4, "atol": 1e-6} if precision == "float32" else {"rtol": 3e-2, "atol": 3e-3}
    cfg = get_preset("smoke")
    cfg.world_model.precision = precision
    torch.manual_seed(0)
    batch = seq_batch()
    eager = make_agent(name, cfg, batch["action"].shape[-1])
    compiled = copy.deepcopy(eager)
    compiled.compile_updates(eager_random=True)
    per_agent = []
    for agent in (eager, compiled):
        torch.manual_seed(1)
        metrics = [agent.update(batch)]
        grads = {n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None}
        metrics.append(agent.update(batch))
        per_agent.append((metrics, grads))
    (m_eager, g_eager), (m_compiled, g_compiled) = per_agent
    for first_e, first_c in zip(m_eager, m_compiled):
        assert set(first_c) == set(first_e)
        for key in first_e:
            torch.testing.assert_close(first_c[key], first_e[key], **tol, msg=key)
    assert set(g_compiled) == set(g_eager) and len(g_eager) > 10
    for n in g_eager:
        torch.testing.assert_close(g_compiled[n], g_eager[n], **tol, msg=n)
    # and it is a different function from the eager one: a changed batch changes the compiled loss
    changed = dict(batch, reward=batch["reward"] + 1.0)
    assert float(compiled.update(changed)["wm/reward_nll"]) > float(m_compiled[-1]["wm/reward_nll"]) + 0.1


@pytest.mark.parametrize("name", ["daydreaming", "dreamerv2"])
def test_bfloat16_mixed_precision_runs_bf16_layers_and_keeps_float32_islands(name):
    """world_model.precision='bfloat16': the updates' convs and hidden layers compute in bf16, while the output
    layers (logits, means, values), the weights, the gradients and the optimizer state stay float32, and the losses
    are those of the float32 update to bf16 rounding."""
    cfg16 = get_preset("smoke")
    cfg16.world_model.precision = "bfloat16"
    batch = seq_batch()
    torch.manual_seed(0)
    fp32 = make_agent(name, get_preset("smoke"), batch["action"].shape[-1])
    torch.manual_seed(0)
    bf16 = make_agent(name, cfg16, batch["action"].shape[-1])
    wm = bf16.world_model
    watched = {"encoder conv 1": (wm.encoder.net[0], torch.bfloat16),
               "critic hidden": (bf16.critic.net[0], torch.bfloat16),
               "rssm post_out": (wm.rssm.post_out, torch.float32),
               "rssm prior_out": (wm.rssm.prior_out, torch.float32),
               "reward output": (wm.reward_head[-1], torch.float32),
               "critic output": (bf16.critic.net[-1], torch.float32),
               "actor output": (bf16.actor.net[-1], torch.float32)}
    seen: dict[str, set] = {key: set() for key in watched}
    for key, (module, _) in watched.items():
        module.register_forward_hook(lambda mod, inp, out, key=key: seen[key].add(out.dtype))
    gru_seen: set[tuple[int, torch.dtype]] = set()  # (rows, dtype) of the GRU's input layer
    wm.rssm.gru_x.register_forward_hook(lambda mod, inp, out: gru_seen.add((out.shape[0], out.dtype)))
    B, T = batch["action"].shape[:2]
    metrics = {}
    for tag, agent in (("fp32", fp32), ("bf16", bf16)):
        torch.manual_seed(1)
        metrics[tag] = agent.update(batch)
    for key, (_, dtype) in watched.items():
        assert seen[key] == {dtype}, f"{key}: outputs {seen[key]}, expected {dtype}"
    # The filter's recurrence (B rows a step) stays float32, where small bf16 matmuls are slower; imagination's
    # (B*T rows a step) runs in bf16.
    assert gru_seen == {(B, torch.float32), (B * T, torch.bfloat16)}, gru_seen
    float_state = list(bf16.parameters()) + [p.grad for p in bf16.parameters() if p.grad is not None] + [
        v for opt in bf16.optimizers.values() for st in opt.state.values() for v in st.values() if v.ndim > 0]
    assert float_state and all(t.dtype == torch.float32 for t in float_state)
    for key in ("wm/loss", "wm/kl", "wm/reward_nll", "critic/loss", "actor/lambda_return"):
        torch.testing.assert_close(metrics["bf16"][key], metrics["fp32"][key], rtol=2e-2, atol=2e-3, msg=key)
    assert float(metrics["bf16"]["wm/loss"]) != float(metrics["fp32"]["wm/loss"])  # bf16 did round somewhere
    # acting stays float32 and sees no autocast
    _, (latent, _) = bf16.act({OBS_IMAGE: batch["image"][:, 0]}, batch["is_first"][:, 0], None, explore=False)
    assert latent.deter.dtype == torch.float32 and gru_seen == {(B, torch.float32), (B * T, torch.bfloat16)}
    with pytest.raises(ValueError, match="WorldModelConfig.precision must be 'float32' or 'bfloat16'"):
        config_mod.WorldModelConfig(precision="float16")


def test_compile_is_refused_for_drqv2():
    from simreal.models.train import TrainArgs
    with pytest.raises(ValueError, match="TrainArgs.compile"):
        TrainArgs(agent="drqv2", compile=True)


# ----- devices ---------------------------------------------------------------------------------------------------------
# This machine has no GPU, so the CUDA path itself is not run here. What --device cuda relies on is tested instead:
# every tensor the updates, imagination and acting make at run time is made on the agent's device.

@pytest.mark.parametrize("name, precision", [(a, "float32") for a in AGENTS] + [("daydreaming", "bfloat16")])
def test_run_time_tensors_follow_the_agents_device(name, precision):
    """A tensor made without ``device=`` (``torch.zeros(n)``) lands on torch's default device. With the default
    set to ``meta`` while the agent lives on the CPU, such a tensor meets the agent's CPU tensors and raises "not
    on the expected device", and a metric made that way comes back on ``meta``."""
    cfg = get_preset("smoke")
    cfg.world_model.precision = precision
    if name == "daydreaming":
        cfg.behavior.intrinsic_scale = 1.0  # the exploration ensemble too
    torch.manual_seed(0)
    agent = make_agent(name, cfg, action_dim=3)
    batch = batch_for(name)
    agent.update(batch)  # Adam makes its step counters on first use without a device, as it does on a GPU too
    obs = {OBS_IMAGE: batch["image"][0, 0].numpy() if name != "drqv2" else batch["image"][0].numpy()}
    default = torch.get_default_device()
    torch.set_default_device("meta")
    try:
        metrics = agent.update(batch)
        action, state = agent.act_numpy(obs, True, None, explore=True)
        action, state = agent.act_numpy(obs, False, state, explore=False)
        if name != "drqv2":
            feats = agent.imagine(agent.initial_state(2)[0], 2)["features"]
    finally:
        torch.set_default_device(default)
    assert agent.device == torch.device("cpu")
    assert {k: v.device.type for k, v in metrics.items()} == {k: "cpu" for k in metrics}
    assert action.shape == (3,) and np.isfinite(action).all()
    if name != "drqv2":
        assert feats.device.type == "cpu" and feats.shape[:2] == (3, 2)


def test_gather_crop_equals_the_slice_crop():
    images = torch.randint(0, 256, (7, 9, 11, 3), dtype=torch.uint8)
    padded = pad_replicate(images, 4)
    off_y, off_x = random_crop_offsets(7, 4, torch.Generator().manual_seed(3))
    sliced = crop_padded(padded, 4, off_y, off_x, gather=False)
    gathered = crop_padded(padded, 4, off_y, off_x, gather=True)
    assert gathered.shape == sliced.shape == images.shape
    assert torch.equal(gathered, sliced)
    assert not torch.equal(sliced, images)  # the offsets did move some images


def test_device_names_are_checked_with_one_line_errors():
    from simreal.models.agent_base import resolve_device
    from simreal.models.train import TrainArgs
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device(" CPU ") == torch.device("cpu") == resolve_device("cpu:0")
    for bad in ("gpu", "mps", ""):
        with pytest.raises(ValueError, match=r"^TrainArgs.device must be 'cpu', 'cuda', 'cuda:N' or 'auto'"):
            TrainArgs(device=bad)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"^TrainArgs.device='cuda', but this torch .* sees no CUDA GPU"):
            TrainArgs(device="cuda")
