"""Update-speed benchmark of the DayDreaming agent against the FLOP floor and a straightforward implementation.

For each preset (smoke, cpu, paper) this times, on synthetic data of the
preset's batch shape:

* one world-model update (eq. (6): encoders, RSSM filtering, heads, InfoNCE, backward, Adam);
* one imagination + actor-critic update (eqs. (7)-(10) over H steps from all B*T posterior states);

and counts their FLOPs with ``torch.utils.flop_counter.FlopCounterMode``
(matmuls and convolutions, forward and backward; elementwise ops are not
counted, so the floor is a lower bound). The floor is FLOPs / the measured
rate of 2048 x 2048 fp32 matmuls on this machine. The same updates are also
run by a *straightforward* PyTorch version (below: a Python loop over time
steps with the encoder called per step on B images, one op per layer,
concatenations instead of split weights, the prior and the heads evaluated
inside the loop, standard NCHW layout, gradients through the imagined
dynamics) that uses the same parameters; its world-model loss is checked
against the optimised one (same seed, same random draws).

    python benchmarks/train.py                     # all presets, torch's default threads
    python benchmarks/train.py --presets cpu paper --threads 2 --repeats 5
    python benchmarks/train.py --presets cpu --no-retain-memory   # glibc's default malloc (page faults)
    python benchmarks/train.py --presets cpu --set behavior.intrinsic_scale=0.05   # with config overrides
    python benchmarks/train.py --presets cpu --threads 2 --breakdown   # plus where the world-model time goes
    python benchmarks/train.py --presets cpu --threads 2 --roofline    # plus each part's unfused-eager roofline
    python benchmarks/train.py --presets cpu --threads 2 --compile     # plus the agent under torch.compile
    python benchmarks/train.py --presets cpu --threads 2 --compile --set world_model.precision=bfloat16   # mixed
    python benchmarks/train.py --presets paper --device cuda --compile --compile-mode reduce-overhead   # on a GPU

``--breakdown`` adds, per preset, a second table: the world-model update split into its measured parts (the
crop, the online encoder's forward + backward, the momentum encoder, the RSSM filter's forward + backward, and
the rest), and every encoder conv's forward, input-gradient, weight-gradient and bias-gradient rates against the
matmul rate, so that the gap between ``ours`` and the floor can be traced to the ops that make it. For the conv that
training runs as im2col + one matmul (the last, with a 2 x 2 output: ``nets.small_output_conv2d``) a second row
gives that path's forward rate and its forward + backward time next to oneDNN's.

``--roofline`` adds, per preset, the floor of the update's exact eager op sequence (benchmarks/_roofline.py): every
aten op the update dispatches, charged the larger of its FLOPs at the matmul rate and its bytes (each tensor read and
written once) at the streaming rate measured here for that size, plus the measured cost of one tiny op under
autograd per op. The issue's FLOP floor charges every FLOP at the rate of a 2048^2 matmul and nothing else; the
roofline shows how much of the gap to it is memory traffic (elementwise ops, small-channel convs) and dispatch
that an unfused eager update cannot avoid, and how far ``ours`` is from *that* floor. A last line per part, from
``torch.profiler``, names the ops whose measured time is furthest above their roofline, and the time spent outside
ops (Python, autograd's engine).

With ``--set`` the overrides apply to both versions' shared agent, but the straightforward version implements
only the default model: it ignores an exploration ensemble (``behavior.intrinsic_scale > 0``) and always runs
in fp32 (``world_model.precision=bfloat16`` times our update under bf16 autocast and adds the floor at the bf16
matmul rate), so its column is then a baseline for the default update, not for the overridden one.

Like ``simreal train``, the benchmark first makes glibc keep freed memory
(models/cpu_memory.py); both versions run under that setting.

With ``--device cuda`` both versions, the batch and the matmul rate (2048^2 fp32 matmuls, at torch's default
``float32_matmul_precision``, i.e. without TF32 unless ``--matmul-precision high``) move to the GPU, and every
timed call ends with ``torch.cuda.synchronize()``. ``--compile-mode reduce-overhead`` compiles with CUDA graphs
(benchmark only: graph outputs are overwritten by the next replay, which the training loop's pending metrics
would not survive). ``--breakdown`` times oneDNN convolutions and stays on the CPU.

This is a benchmark, not a test: it prints a table and asserts nothing.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from typing import Callable

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from _roofline import RooflineMode, measured_op_seconds, memory_bandwidth_curve, op_overhead_s, record_ops
from _timing import median_seconds
from simreal.models import losses
from simreal.models.agent_base import resolve_device
from simreal.models.agents import make_agent
from simreal.models.config import apply_overrides, get_preset
from simreal.models.cpu_memory import retain_freed_memory
from simreal.models.cpu_steal import StealMeter
from simreal.models.dreamer import DreamerAgent
from simreal.models.nets import preprocess_images, small_output_conv2d
from simreal.models.rssm import RSSMState, sample_straight_through


DEVICE = torch.device("cpu")  # main() sets it from --device


def sync() -> None:
    """Wait for the device's queued work (a no-op on the CPU, where every op returns when done)."""
    if DEVICE.type == "cuda":
        torch.cuda.synchronize(DEVICE)


def matmul_rate_flops(n: int = 2048, seconds: float = 2.0, dtype: torch.dtype = torch.float32) -> float:
    """Median FLOP/s of n x n matmuls (fp32 unless ``dtype``) on ``DEVICE`` over about ``seconds``."""
    a, b = torch.randn(n, n, dtype=dtype, device=DEVICE), torch.randn(n, n, dtype=dtype, device=DEVICE)
    for _ in range(3):
        a @ b
    sync()
    rates = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end or len(rates) < 5:
        t = time.perf_counter()
        a @ b
        sync()
        rates.append(2 * n**3 / (time.perf_counter() - t))
    return statistics.median(rates)


def synthetic_batch(B: int, T: int, action_dim: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    batch = {"image": torch.randint(0, 256, (B, T, 64, 64, 3), dtype=torch.uint8, generator=g),
             "action": torch.rand(B, T, action_dim, generator=g) * 2 - 1,
             "reward": torch.rand(B, T, generator=g), "is_first": is_first,
             "is_terminal": torch.zeros(B, T, dtype=torch.bool)}
    return {k: v.to(DEVICE) for k, v in batch.items()}


# ----- the straightforward version ----------------------------------------------------------------------------------

def naive_random_crop(images_u8: torch.Tensor, pad_px: int) -> torch.Tensor:
    """The obvious random shift: per-pixel advanced indexing with clamped (edge-replicated) indices.

    Draws its offsets in the same order as ``nets.random_crop`` (y then x, one (N,) draw each), so both see the
    same crops after the same seed.
    """
    n, height, width, _ = images_u8.shape
    device = images_u8.device
    off_y = torch.randint(0, 2 * pad_px + 1, (n,)).to(device)
    off_x = torch.randint(0, 2 * pad_px + 1, (n,)).to(device)
    rows = (torch.arange(height, device=device)[None] + off_y[:, None] - pad_px).clamp(0, height - 1)
    cols = (torch.arange(width, device=device)[None] + off_x[:, None] - pad_px).clamp(0, width - 1)
    return images_u8[torch.arange(n, device=device)[:, None, None], rows[:, :, None], cols[:, None, :]]


def naive_sequential(net: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """Run an encoder / MLP ``Sequential`` layer by layer with torch's own ``F.elu`` for its activations."""
    for layer in net:
        x = layer(x) if isinstance(layer, (torch.nn.Linear, torch.nn.Conv2d)) else F.elu(x)
    return x

class Straightforward:
    """The same agent, computed the obvious way (see the module docstring); shares nothing with the fast path."""

    def __init__(self, agent: DreamerAgent):
        self.agent = agent
        wm = agent.world_model
        for module in (wm.encoder, wm.momentum_encoder):
            module.to(memory_format=torch.contiguous_format)

    def _weights(self) -> dict[str, torch.Tensor]:
        rssm = self.agent.world_model.rssm
        D = rssm.deter_dim
        return {
            "in_w": torch.cat([rssm.in_stoch.weight, rssm.in_action.weight], 1), "in_b": rssm.in_action.bias,
            "gru_w": torch.cat([rssm.gru_x.weight, rssm.h_proj.weight[:3 * D]], 1), "gru_b": rssm.gru_x.bias,
            "post_w": torch.cat([rssm.h_proj.weight[3 * D:], rssm.post_embed.weight], 1), "post_b": rssm.post_embed.bias,
        }

    def _step(self, w: dict[str, torch.Tensor], deter: torch.Tensor, stoch: torch.Tensor, action: torch.Tensor):
        rssm = self.agent.world_model.rssm
        x = F.elu(F.linear(torch.cat([stoch, action], -1), w["in_w"], w["in_b"]))
        reset, cand, update = F.linear(torch.cat([x, deter], -1), w["gru_w"], w["gru_b"]).chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        deter = update * cand + (1 - update) * deter
        prior = rssm.prior_out(F.elu(rssm.prior_hidden(deter))).unflatten(-1, (rssm.groups, rssm.classes))
        return deter, prior

    def world_model_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, RSSMState]:
        wm = self.agent.world_model
        rssm, cfg = wm.rssm, wm.cfg
        images = batch["image"]
        B, T = images.shape[:2]
        flat = images.flatten(0, 1)
        view1 = naive_random_crop(flat, cfg.crop_pad_px).unflatten(0, (B, T))
        view2 = naive_random_crop(flat, cfg.crop_pad_px).unflatten(0, (B, T))
        w = self._weights()
        deter = torch.zeros(B, rssm.deter_dim, device=images.device)
        stoch = torch.zeros(B, rssm.stoch_dim, device=images.device)
        deters, stochs, rewards, conts, embeds, keys, feats = [], [], [], [], [], [], []
        post_l, prior_l = [], []
        for t in range(T):
            keep = (~batch["is_first"][:, t]).float()[:, None]
            embed = naive_sequential(wm.encoder.net, preprocess_images(view1[:, t]).contiguous()).flatten(1)
            with torch.no_grad():
                keys.append(wm.momentum_proj(naive_sequential(wm.momentum_encoder.net, preprocess_images(view2[:, t]).contiguous()).flatten(1)))
            deter, prior = self._step(w, deter * keep, stoch * keep, batch["action"][:, t] * keep)
            logits = rssm.post_out(F.elu(F.linear(torch.cat([deter, embed], -1), w["post_w"], w["post_b"])))
            sample, logits = sample_straight_through(logits.unflatten(-1, (rssm.groups, rssm.classes)), rssm.unimix)
            stoch = sample.flatten(-2)
            feat = torch.cat([deter, stoch], -1)
            rewards.append(naive_sequential(wm.reward_head, feat).squeeze(-1))
            if wm.continue_head is not None:
                conts.append(naive_sequential(wm.continue_head, feat).squeeze(-1))
            post_l.append(logits)
            prior_l.append(prior)
            deters.append(deter)
            stochs.append(stoch)
            embeds.append(embed)
            feats.append(feat)
        post_logits, prior_logits = torch.stack(post_l, 1), torch.stack(prior_l, 1)
        kl_term, _ = losses.kl_loss(post_logits, prior_logits, cfg.kl_balance, cfg.kl_free_nats)
        reward_logp = losses.reward_log_prob(torch.stack(rewards, 1), batch["reward"])
        cont_logp = None
        if conts:
            cont_logp = -F.binary_cross_entropy_with_logits(torch.stack(conts, 1), (~batch["is_terminal"]).float(),
                                                            reduction="none")
        # same sample order as the fast path: (b, t) -> b*T + t
        embed_all = torch.stack(embeds, 1).flatten(0, 1)
        feat_all = torch.stack(feats, 1).flatten(0, 1)
        key_all = torch.stack(keys, 1).flatten(0, 1)
        rep, _ = losses.contrastive_loss(wm.embed_proj(embed_all), wm.latent_proj(feat_all), key_all,
                                         wm.w_embed, wm.w_latent)
        loss = losses.elbo_loss(kl_term, rep, reward_logp, cfg.kl_scale, cont_logp, cfg.reward_loss_scale)
        return loss, RSSMState(torch.stack(deters, 1), torch.stack(stochs, 1))

    def update_world_model(self, batch: dict[str, torch.Tensor]) -> RSSMState:
        agent = self.agent
        loss, post = self.world_model_loss(batch)
        opt = agent.optimizers["world_model"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(agent._wm_params, agent.wm_cfg.grad_clip_norm)
        opt.step()
        agent.world_model.update_momentum()
        return post.detach()

    def update_behavior(self, post: RSSMState) -> None:
        agent, cfg = self.agent, self.agent.ac_cfg
        wm, rssm = agent.world_model, agent.world_model.rssm
        w = self._weights()
        deter, stoch = post.deter.flatten(0, 1), post.stoch.flatten(0, 1)
        rewards, conts, values, slow_values, log_probs, entropies = [], [], [], [], [], []
        feat = torch.cat([deter, stoch], -1)
        for _ in range(cfg.imag_horizon):
            values.append(naive_sequential(agent.critic.net, feat.detach()).squeeze(-1))
            slow_values.append(naive_sequential(agent.slow_critic.net, feat).squeeze(-1).detach())
            dynamics = cfg.actor_grad == "dynamics"
            mean, std = naive_sequential(agent.actor.net, feat if dynamics else feat.detach()).chunk(2, -1)
            std = (agent.actor.max_std - agent.actor.min_std) * torch.sigmoid(std + 2.0) + agent.actor.min_std
            dist = torch.distributions.Normal(torch.tanh(mean), std)
            action = dist.rsample() if dynamics else dist.sample()
            log_probs.append(dist.log_prob(action.detach()).sum(-1))
            entropies.append(dist.entropy().sum(-1))
            deter, prior = self._step(w, deter, stoch, action.clamp(-1, 1))
            sample, _ = sample_straight_through(prior, rssm.unimix)
            stoch = sample.flatten(-2)
            feat = torch.cat([deter, stoch], -1)
            rewards.append(naive_sequential(wm.reward_head, feat).squeeze(-1))
            conts.append(torch.sigmoid(naive_sequential(wm.continue_head, feat).squeeze(-1)) if wm.continue_head is not None
                         else torch.ones_like(rewards[-1]))
        slow_values.append(naive_sequential(agent.slow_critic.net, feat).squeeze(-1).detach())
        reward, discount = torch.stack(rewards), cfg.discount * torch.stack(conts)
        slow = torch.stack(slow_values)
        target = losses.lambda_return(reward, slow, discount, cfg.lambda_)
        weight = torch.cat([torch.ones_like(discount[:1]), discount[:-1]], 0).cumprod(0).detach()
        a_loss = losses.actor_loss(torch.stack(log_probs), torch.stack(entropies), target, slow[:-1], weight,
                                   cfg.actor_entropy, cfg.actor_grad)
        c_loss = losses.critic_loss(torch.stack(values), target.detach(), weight)
        for key in ("actor", "critic"):
            agent.optimizers[key].zero_grad()
        (a_loss + c_loss).backward()
        for key, params in (("actor", agent._actor_params), ("critic", agent._critic_params)):
            torch.nn.utils.clip_grad_norm_(params, agent.wm_cfg.grad_clip_norm)
            agent.optimizers[key].step()


# ----- measurement ----------------------------------------------------------------------------------------------------

def count_flops(fn: Callable[[], object]) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


HEADER = (f"{'preset':<6} {'part':<15} {'B x T':>7} {'GFLOP':>8} {'GF/s mm':>8} {'floor s':>8} {'ours s':>8} "
          f"{'ours/floor':>10} {'naive s':>8} {'speedup':>8}")
COMPILED_HEADER = f" {'compiled s':>10} {'c/floor':>7} {'c speedup':>9}"


def print_row(r: dict) -> None:
    line = (f"{r['preset']:<6} {r['part']:<15} {r['B']:>3}x{r['T']:<3} {r['flops'] / 1e9:>8.2f} "
            f"{r['rate'] / 1e9:>8.1f} {r['floor_s']:>8.3f} {r['fast_s']:>8.3f} {r['fast_s'] / r['floor_s']:>10.2f} "
            f"{r['naive_s']:>8.3f} {r['naive_s'] / r['fast_s']:>8.2f}")
    if "compiled_s" in r:
        line += (f" {r['compiled_s']:>10.3f} {r['compiled_s'] / r['floor_s']:>7.2f} "
                 f"{r['naive_s'] / r['compiled_s']:>9.2f}")
    print(line, flush=True)


def bench_preset(preset: str, repeats: int, rate: float, action_dim: int = 3, overrides: tuple[str, ...] = (),
                 compiled: bool = False, compile_mode: str | None = None, roofline: dict | None = None) -> list[dict]:
    cfg = apply_overrides(get_preset(preset), overrides)
    B, T = cfg.loop.batch_size, cfg.loop.seq_len
    torch.manual_seed(0)
    fast = make_agent("daydreaming", cfg, action_dim).to(DEVICE)
    slow_agent = copy.deepcopy(fast)
    naive = Straightforward(slow_agent)
    batch = synthetic_batch(B, T, action_dim)
    # correctness: same parameters, same random draws -> same loss
    torch.manual_seed(1)
    with torch.no_grad():
        loss_fast = float(fast.world_model.loss(batch)[0])
        torch.manual_seed(1)
        loss_naive = float(naive.world_model_loss(batch)[0])
    comp = None
    if compiled:
        comp = copy.deepcopy(fast)
        comp.compile_updates(mode=compile_mode)
    post = fast.update_world_model(batch)[0]
    rows = []
    parts = {
        "world model": (lambda: fast.update_world_model(batch), lambda: naive.update_world_model(batch),
                        lambda: comp.update_world_model(batch)),
        "imagination+AC": (lambda: fast.update_behavior(post), lambda: naive.update_behavior(post),
                           lambda: comp.update_behavior(post)),
    }
    compile_s: dict[str, float] = {}
    ops: dict[str, RooflineMode] = {}
    op_times: dict[str, tuple[dict[str, float], float]] = {}  # part -> (seconds by op name, profiled wall s)
    for part, (fast_fn, naive_fn, comp_fn) in parts.items():
        flops = count_flops(fast_fn)  # the compiled version runs the same ops (the counter cannot see inside it)
        naive_flops = count_flops(naive_fn)
        if roofline is not None:
            ops[part] = record_ops(fast_fn)
            names = {name for name, _, _ in ops[part].ops}
            op_times[part] = measured_op_seconds(fast_fn, names)
        if comp is not None:
            t = time.perf_counter()
            comp_fn()  # compiles the forward and backward graphs
            sync()
            compile_s[part] = time.perf_counter() - t
        # On a shared machine the rate drifts: measure it right before and after each timing, use the mean.
        rate_before = matmul_rate_flops(seconds=0.5) if rate <= 0 else rate
        t_fast, t_naive, *t_comp = median_seconds((fast_fn, naive_fn) + ((comp_fn,) if comp is not None else ()),
                                                  repeats, sync=sync)
        local_rate = 0.5 * (rate_before + (matmul_rate_flops(seconds=0.5) if rate <= 0 else rate))
        rows.append({"preset": preset, "part": part, "B": B, "T": T, "flops": flops, "naive_flops": naive_flops,
                     "floor_s": flops / local_rate, "fast_s": t_fast, "naive_s": t_naive, "rate": local_rate})
        if t_comp:
            rows[-1]["compiled_s"] = t_comp[0]
        print_row(rows[-1])
    keys = ("flops", "naive_flops", "floor_s", "fast_s", "naive_s") + (("compiled_s",) if comp is not None else ())
    total = {"preset": preset, "part": "total update", "B": B, "T": T, **{k: sum(r[k] for r in rows) for k in keys},
             "rate": sum(r["flops"] for r in rows) / sum(r["floor_s"] for r in rows)}
    rows.append(total)
    print_row(total)
    print(f"  {preset}: loss check fast {loss_fast:.6f} vs straightforward {loss_naive:.6f} "
          f"(|diff| {abs(loss_fast - loss_naive):.2e})")
    print(f"  {preset}: targets: 1.5x floor = {1.5 * total['floor_s']:.3f} s; 2x the straightforward = "
          f"{total['naive_s'] / 2:.3f} s = {total['naive_s'] / 2 / total['floor_s']:.2f}x the floor "
          f"(the straightforward version itself runs at {total['naive_s'] / total['floor_s']:.2f}x the floor)")
    if cfg.world_model.precision == "bfloat16":
        bf16_floor_s = total["flops"] / matmul_rate_flops(seconds=1.0, dtype=torch.bfloat16)
        compiled = f", compiled {total['compiled_s'] / bf16_floor_s:.2f}x" if comp is not None else ""
        print(f"  {preset}: world_model.precision=bfloat16: 'ours' and 'compiled' run under bf16 autocast, the "
              f"straightforward version and the loss check in fp32; at the 2048^2 bf16 matmul rate the floor is "
              f"{bf16_floor_s:.3f} s (ours {total['fast_s'] / bf16_floor_s:.2f}x{compiled})")
    if roofline is not None:
        print_roofline(preset, rows, ops, op_times, **roofline)
    if comp is not None:
        print(f"  {preset}: torch.compile (agent.compile_updates(), simreal train --compile): first calls "
              + ", ".join(f"{part} {seconds:.1f} s" for part, seconds in compile_s.items())
              + " (compiling forward and backward; inductor caches them on disk for later processes)")
    return rows


def print_roofline(preset: str, rows: list[dict], ops: dict[str, RooflineMode],
                   op_times: dict[str, tuple[dict[str, float], float]], bandwidth: list[tuple[int, float]],
                   op_overhead: float, cache_bytes: int) -> None:
    """The unfused-eager roofline of each part of ``rows`` (benchmarks/_roofline.py), next to its measured time."""
    print(f"  {preset}: unfused-eager roofline (every aten op: max(FLOPs / the matmul rate, bytes / the streaming "
          f"rate at its size) + {op_overhead * 1e6:.1f} us of dispatch per op):")
    print(f"    {'part':<15} {'ops':>6} {'GB':>6} {'>L2 GB':>7} {'FLOP s':>7} {'roof s':>7} {'+disp s':>7} "
          f"{'ours s':>7} {'ours/roof':>9}  memory-bound ops (s above their FLOP time)")
    summaries = {r["part"]: ops[r["part"]].summary(r["rate"], bandwidth, op_overhead, cache_bytes)
                 for r in rows if r["part"] in ops}
    total = {"ops": 0, "bytes": 0, "dram_bytes": 0, "roofline_s": 0.0, "overhead_s": 0.0, "fast_s": 0.0}
    for r in rows:
        if r["part"] not in summaries:
            continue
        s = summaries[r["part"]]
        floor_s = s["roofline_s"] + s["overhead_s"]
        top = ", ".join(f"{name.removeprefix('aten.')} {sec:.3f}" for name, sec in list(s["memory_bound_s"].items())[:4])
        print(f"    {r['part']:<15} {s['ops']:>6} {s['bytes'] / 1e9:>6.2f} {s['dram_bytes'] / 1e9:>7.2f} "
              f"{r['floor_s']:>7.3f} {s['roofline_s']:>7.3f} {floor_s:>7.3f} {r['fast_s']:>7.3f} "
              f"{r['fast_s'] / floor_s:>9.2f}  {top}")
        for k in ("ops", "bytes", "dram_bytes", "roofline_s", "overhead_s"):
            total[k] += s[k]
        total["fast_s"] += r["fast_s"]
    floor_s = total["roofline_s"] + total["overhead_s"]
    flop_floor_s = sum(r["floor_s"] for r in rows if r["part"] in summaries)
    print(f"    {'total update':<15} {total['ops']:>6} {total['bytes'] / 1e9:>6.2f} {total['dram_bytes'] / 1e9:>7.2f} "
          f"{flop_floor_s:>7.3f} {total['roofline_s']:>7.3f} {floor_s:>7.3f} {total['fast_s']:>7.3f} "
          f"{total['fast_s'] / floor_s:>9.2f}  (roofline + dispatch = {floor_s / flop_floor_s:.2f}x the FLOP floor)")
    print("    where the time goes (torch.profiler, one profiled call's mean over 3): the ops furthest above their "
          "roofline, measured ms / roofline ms, and the time outside ops (Python, autograd's engine, the profiler)")
    for r in rows:
        if r["part"] not in op_times:
            continue
        measured, wall_s = op_times[r["part"]]
        by_name = summaries[r["part"]]["roofline_by_name_s"]
        gaps = sorted(measured, key=lambda n: by_name.get(n, 0.0) - measured[n])[:6]
        in_ops_s = sum(measured.values())
        print(f"    {r['part']:<15} " + ", ".join(
            f"{n.removeprefix('aten.')} {measured[n] * 1e3:.0f}/{by_name.get(n, 0.0) * 1e3:.0f}" for n in gaps)
            + f"; outside ops {max(wall_s - in_ops_s, 0.0) * 1e3:.0f} of {wall_s * 1e3:.0f}")


def _median_s(fn: Callable[[], object], repeats: int) -> float:
    return median_seconds((fn,), repeats, sync=sync)[0]


def bench_breakdown(preset: str, repeats: int, rate: float, action_dim: int = 3, overrides: tuple[str, ...] = (),
                    ) -> None:
    """Print where one world-model update's time goes (parts, then every encoder conv) against the floor."""
    cfg = apply_overrides(get_preset(preset), overrides)
    B, T = cfg.loop.batch_size, cfg.loop.seq_len
    torch.manual_seed(0)
    agent = make_agent("daydreaming", cfg, action_dim)
    wm = agent.world_model
    batch = synthetic_batch(B, T, action_dim)
    view_online, view_momentum = wm.views(batch["image"])
    embed = wm.encoder(view_online).detach().unflatten(0, (B, T)).requires_grad_(True)

    def online_encoder() -> None:
        wm.encoder(view_online).sum().backward()

    def momentum_encoder() -> None:
        with torch.no_grad():
            wm.momentum_encoder(view_momentum)

    def rssm_filter() -> None:
        post, post_logits, prior_logits = wm.rssm.observe(embed, batch["action"], batch["is_first"])
        (post.features().sum() + post_logits.sum() + prior_logits.sum()).backward()

    parts = [("crop + preprocess", lambda: wm.views(batch["image"])),
             ("online encoder fwd+bwd", online_encoder), ("momentum encoder fwd", momentum_encoder),
             ("RSSM filter fwd+bwd", rssm_filter)]
    total_flops = count_flops(lambda: agent.update_world_model(batch))
    total_s = _median_s(lambda: agent.update_world_model(batch), repeats)
    print(f"\n{preset}: world-model update, {B}x{T}: {total_s * 1e3:.1f} ms, floor {total_flops / rate * 1e3:.1f} ms "
          f"({total_flops / 1e9:.2f} GFLOP at the {rate / 1e9:.1f} GFLOP/s matmul rate)")
    print(f"  {'part':<26} {'ms':>8} {'share':>6} {'GFLOP':>7} {'GF/s':>6} {'floor ms':>8}")
    rest_s, rest_flops = total_s, total_flops
    for name, fn in parts:
        flops, seconds = count_flops(fn), _median_s(fn, repeats)
        rest_s, rest_flops = rest_s - seconds, rest_flops - flops
        print(f"  {name:<26} {seconds * 1e3:>8.1f} {seconds / total_s:>6.0%} {flops / 1e9:>7.2f} "
              f"{flops / seconds / 1e9:>6.1f} {flops / rate * 1e3:>8.1f}")
    print(f"  {'rest (heads, losses, Adam)':<26} {rest_s * 1e3:>8.1f} {rest_s / total_s:>6.0%} {rest_flops / 1e9:>7.2f} "
          f"{rest_flops / max(rest_s, 1e-9) / 1e9:>6.1f} {rest_flops / rate * 1e3:>8.1f}")
    print("  (rest: the update's total less the parts above: reward head, InfoNCE, KL, their backward, Adam, the EMA)")
    print(f"  {'encoder conv':<26} {'fwd GF/s':>9} {'d input':>8} {'d weight':>9} {'d bias ms':>9}  (GF/s; "
          f"the matmul rate is {rate / 1e9:.1f})")
    x = view_online
    convs = [m for m in wm.encoder.net if isinstance(m, torch.nn.Conv2d)]
    conv_s, conv_flops = 0.0, 0.0  # the convs' share of an update: online fwd + grads, momentum fwd
    for i, conv in enumerate(convs):
        y = conv(x).detach()
        grad = torch.randn_like(y)
        flops = count_flops(lambda: conv(x))
        args = (conv.stride, conv.padding, conv.dilation, False, [0, 0], conv.groups)
        w = conv.weight.detach()

        def backward(mask: list[bool]) -> Callable[[], object]:
            return lambda: torch.ops.aten.convolution_backward(grad, x, w, [w.shape[0]], *args, mask)

        fwd_s = _median_s(lambda: F.conv2d(x, w, conv.bias, conv.stride, conv.padding, conv.dilation, conv.groups),
                          repeats)
        din_s = _median_s(backward([True, False, False]), repeats)
        dw_s = _median_s(backward([False, True, False]), repeats)
        dwb_s = _median_s(backward([False, True, True]), repeats)
        name = f"{i + 1}: {conv.in_channels}->{conv.out_channels}, out {y.shape[-1]}x{y.shape[-1]}"
        grads_s = dwb_s + (din_s if i > 0 else 0.0)  # the first conv's input gradient is never computed
        conv_s, conv_flops = conv_s + 2 * fwd_s + grads_s, conv_flops + (3 if i > 0 else 2) * flops + flops
        print(f"  {name:<26} {flops / fwd_s / 1e9:>9.1f} {flops / din_s / 1e9:>8.1f} {flops / dw_s / 1e9:>9.1f} "
              f"{(dwb_s - dw_s) * 1e3:>9.1f}")
        if wm.encoder.small_output[i]:
            x_g, w_g, b_g = (t.detach().clone().requires_grad_(True) for t in (x, conv.weight, conv.bias))

            def im2col_fwd_bwd() -> None:
                small_output_conv2d(x_g, w_g, b_g, conv.stride).backward(grad)

            def onednn_fwd_bwd() -> None:
                F.conv2d(x_g, w_g, b_g, conv.stride).backward(grad)

            im_fwd_s = _median_s(lambda: small_output_conv2d(x, w, conv.bias, conv.stride), repeats)
            im_all_s, dnn_all_s = median_seconds((im2col_fwd_bwd, onednn_fwd_bwd), repeats, sync=sync)
            print(f"  {'  as im2col (trained so)':<26} {flops / im_fwd_s / 1e9:>9.1f}  fwd + d input + d weight + d bias: "
                  f"{im_all_s * 1e3:.1f} ms ({3 * flops / im_all_s / 1e9:.1f} GF/s), oneDNN {dnn_all_s * 1e3:.1f} ms "
                  f"({3 * flops / dnn_all_s / 1e9:.1f} GF/s)")
            conv_s += im_all_s + im_fwd_s - (2 * fwd_s + grads_s)  # training's path instead of oneDNN's
        x = F.elu(y)
    print("  (the first conv's input gradient is never computed in training: images need none)")
    print(f"  the convs alone, at these rates (online fwd + grads, momentum fwd): {conv_s * 1e3:.1f} ms for "
          f"{conv_flops / 1e9:.2f} GFLOP, {conv_s * rate / conv_flops:.2f}x their floor; that is "
          f"{conv_s * rate / total_flops:.2f}x the world-model update's floor before anything else runs")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", nargs="+", default=["smoke", "cpu", "paper"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--no-retain-memory", action="store_true",
                        help="leave glibc's malloc as it is (mmap + trim: large tensors page-fault on every update)")
    parser.add_argument("--set", nargs="*", default=[], metavar="SECTION.FIELD=VALUE",
                        help="config overrides, as for simreal train --set")
    parser.add_argument("--breakdown", action="store_true",
                        help="also split each preset's world-model update into parts and encoder convs")
    parser.add_argument("--compile", action="store_true",
                        help="also time the agent under torch.compile (agent.compile_updates(); columns 'compiled s', "
                             "'c/floor', 'c speedup'); the first call of each part compiles, for minutes")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (both versions and the matmul rate)")
    parser.add_argument("--compile-mode", default=None, choices=["default", "reduce-overhead", "max-autotune"],
                        help="torch.compile mode of --compile (reduce-overhead: CUDA graphs, on a GPU)")
    parser.add_argument("--matmul-precision", default=None, choices=["highest", "high", "medium"],
                        help="torch.set_float32_matmul_precision (high: TF32 on a GPU); default: torch's")
    parser.add_argument("--roofline", action="store_true",
                        help="also print each part's unfused-eager roofline: every aten op's FLOPs and bytes against "
                             "the matmul rate and the measured streaming rates, plus a dispatch cost per op")
    parser.add_argument("--l2-bytes", type=int, default=1_310_720,
                        help="with --roofline: ops moving at most this many bytes are charged their FLOPs only "
                             "(default: 1.25 MiB, one core's L2 on the Xeons this was written on)")
    parser.add_argument("--fixed-rate", action="store_true",
                        help="use one matmul rate measured at start (default: re-measure around every part)")
    args = parser.parse_args()
    global DEVICE
    try:
        DEVICE = resolve_device(args.device, "--device")
    except ValueError as exc:
        parser.error(str(exc))
    if args.breakdown and DEVICE.type != "cpu":
        parser.error("--breakdown times oneDNN convolutions on the CPU; run it without --device cuda")
    if args.matmul_precision is not None:
        torch.set_float32_matmul_precision(args.matmul_precision)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    retained = False if args.no_retain_memory else retain_freed_memory()
    rate = matmul_rate_flops()
    where = (f"{torch.cuda.get_device_name(DEVICE)} (CUDA {torch.version.cuda}), float32 matmul precision "
             f"{torch.get_float32_matmul_precision()}" if DEVICE.type == "cuda" else f"{torch.get_num_threads()} threads")
    print(f"torch {torch.__version__}, {DEVICE}: {where}; "
          f"2048^2 fp32 matmul: {rate / 1e9:.1f} GFLOP/s; freed memory retained (mallopt): {retained}")
    if args.set:
        print(f"config overrides: {' '.join(args.set)}")
    roofline = None
    if args.roofline:
        if DEVICE.type != "cpu":
            parser.error("--roofline measures the CPU's streaming rates; run it without --device cuda")
        curve = memory_bandwidth_curve()
        roofline = {"bandwidth": curve, "op_overhead": op_overhead_s(), "cache_bytes": args.l2_bytes}
        print("streaming rate (best of copy and add) by bytes moved: "
              + ", ".join(f"{size >> 20} MiB {r / 1e9:.1f} GB/s" for size, r in curve)
              + f"; one tiny eager op: {roofline['op_overhead'] * 1e6:.2f} us")
    header = HEADER + (COMPILED_HEADER if args.compile else "")
    print(header)
    print("-" * len(header))
    rows = []
    for preset in args.presets:
        steal = StealMeter()
        rows += bench_preset(preset, args.repeats, rate if args.fixed_rate else 0.0, overrides=tuple(args.set),
                             compiled=args.compile, compile_mode=args.compile_mode, roofline=roofline)
        steal_frac = steal.lap()
        if steal_frac is not None:
            print(f"  {preset}: CPU steal while it ran: {steal_frac:.1%} of the machine's CPU time went to other "
                  f"guests of the host" + (" (above 2%: these seconds are not a quiet machine's)"
                                           if steal_frac > 0.02 else ""))
    print("FLOPs: FlopCounterMode (matmul + conv, fwd + bwd) of our update; the straightforward version counts "
          + ", ".join(f"{r['naive_flops'] / r['flops']:.2f}x" for r in rows if r["part"] == "total update")
          + " of ours (it also differentiates through the imagined dynamics).")
    if args.breakdown:
        for preset in args.presets:
            bench_breakdown(preset, args.repeats, rate, overrides=tuple(args.set))


if __name__ == "__main__":
    main()
