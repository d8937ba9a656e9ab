"""Network building blocks: image preprocessing and random crop, CNN encoder/decoder, MLPs.

Images arrive as uint8 ``(B, T, H, W, 3)`` (env and dataset layout) and leave
:func:`preprocess_images` as float ``(B*T, 3, H, W)`` in [-0.5, 0.5], in
channels_last memory format (which oneDNN convolutions prefer on CPU).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def random_crop_offsets(n: int, pad_px: int, generator: torch.Generator | None = None,
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image integer offsets (n,), (n,) in [0, 2 * pad_px] of a random crop: DrQ's random shift.

    Drawn on the CPU (from ``generator`` or torch's CPU generator) whatever device the images are on, so a
    seeded run crops the same way on every device.
    """
    off_y = torch.randint(0, 2 * pad_px + 1, (n,), generator=generator, device="cpu")
    off_x = torch.randint(0, 2 * pad_px + 1, (n,), generator=generator, device="cpu")
    return off_y, off_x


def pad_replicate(images: torch.Tensor, pad_px: int) -> torch.Tensor:
    """Edge-replicate padding of (N, H, W, C) images by ``pad_px`` on each side -> (N, H + 2p, W + 2p, C).

    Slice copies into a preallocated tensor (interior, then the edge rows and
    columns by broadcasting): on uint8 NHWC this is several times faster than
    ``F.pad(mode='replicate')`` or ``index_select`` with clamped indices.
    """
    n, height, width, channels = images.shape
    p = pad_px
    out = images.new_empty((n, height + 2 * p, width + 2 * p, channels))
    out[:, p:p + height, p:p + width] = images
    out[:, :p, p:p + width] = images[:, :1]
    out[:, p + height:, p:p + width] = images[:, -1:]
    out[:, :, :p] = out[:, :, p:p + 1]
    out[:, :, p + width:] = out[:, :, p + width - 1:p + width]
    return out


def crop_padded(padded: torch.Tensor, pad_px: int, off_y: torch.Tensor, off_x: torch.Tensor,
                gather: bool | None = None) -> torch.Tensor:
    """Crop image n of ``padded`` (N, H + 2p, W + 2p, C) at (off_y[n], off_x[n]) back to (N, H, W, C).

    On the CPU (``gather=None`` there, or ``False``): one slice per image, stacked; each slice is H contiguous
    rows of W * C values, so the copy runs at memcpy speed (per-pixel advanced indexing of the same crop was
    about 10x slower on uint8). On an accelerator (``gather=None`` there, or ``True``): one advanced-indexing
    gather, a single kernel instead of N slice copies. Both give the same crops (tested). The offsets may live
    on the CPU (they are drawn there, from torch's CPU generator, whatever the images' device).
    """
    height, width = padded.shape[1] - 2 * pad_px, padded.shape[2] - 2 * pad_px
    if gather is None:
        gather = padded.device.type != "cpu"
    if not gather:
        return torch.stack([padded[i, y:y + height, x:x + width]
                            for i, (y, x) in enumerate(zip(off_y.tolist(), off_x.tolist()))])
    device = padded.device
    rows = off_y.to(device)[:, None] + torch.arange(height, device=device)  # (N, H)
    cols = off_x.to(device)[:, None] + torch.arange(width, device=device)  # (N, W)
    index = torch.arange(padded.shape[0], device=device)[:, None, None]
    return padded[index, rows[:, :, None], cols[:, None, :]]


def random_crop(images: torch.Tensor, pad_px: int, generator: torch.Generator | None = None, views: int = 1,
                ) -> torch.Tensor | list[torch.Tensor]:
    """Random crop (DrQ's random shift) of images (N, H, W, C): pad by ``pad_px`` (edge replicate), crop back.

    Each image gets its own offset. With ``views > 1`` a list of that many
    independently cropped copies is returned, sharing one padded copy (the
    contrastive loss needs two views of every frame).
    """
    if pad_px == 0:
        return images if views == 1 else [images] * views
    padded = pad_replicate(images, pad_px)
    out = [crop_padded(padded, pad_px, *random_crop_offsets(images.shape[0], pad_px, generator)) for _ in range(views)]
    return out[0] if views == 1 else out


def preprocess_images(images_u8: torch.Tensor) -> torch.Tensor:
    """uint8 (N, H, W, 3) -> float (N, 3, H, W) in [-0.5, 0.5], channels_last strides."""
    if images_u8.dtype != torch.uint8 or images_u8.ndim != 4 or images_u8.shape[-1] != 3:
        raise ValueError(f"images must be uint8 (N, H, W, 3), got dtype={images_u8.dtype} shape={tuple(images_u8.shape)}")
    # permute of an NHWC tensor is already channels_last; the float conversion preserves the strides.
    return images_u8.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)


class _ELUFunction(torch.autograd.Function):
    """ELU (alpha = 1) that saves its output, not its input, and differentiates from it in one kernel.

    The forward is torch's fused ELU kernel; the backward is
    ``aten.elu_backward(..., is_result=True)``: 1 where out > 0, else
    exp(x) = out + 1, one pass over the tensors. Saving the output lets the
    pre-activation (a conv or linear output no other backward needs) be freed,
    as an in-place ELU would. This replaced an exp-based form,
    ``exp(min(x, 0)) - 1 + max(x, 0)`` with a two-op backward, which had been
    faster on the machine of 2026-12-13 (its ``expm1`` ran ~3x slower than
    ``exp``). On the 2-core AVX-512 Xeon of 2026-12-17 (torch 2.13, no AMX)
    torch's kernels won both ways: on 7.9 M floats the forward took 9.2 ms
    against 15.7, the backward 4.9 against 10.4, and a whole eager update
    (``agent.update``, medians of interleaved runs) went from 0.524 to 0.468 s
    in the cpu preset and from 5.66 to 4.77 s in the paper preset.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        out = F.elu(x)
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        (out,) = ctx.saved_tensors
        return torch.ops.aten.elu_backward(grad, 1.0, 1.0, 1.0, True, out)


def elu(x: torch.Tensor) -> torch.Tensor:
    """ELU with alpha = 1 (DreamerV2's activation), the fast form of :class:`_ELUFunction`."""
    return _ELUFunction.apply(x)


class ELU(nn.Module):
    """Module form of :func:`elu`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return elu(x)


@torch.library.custom_op("simreal::fold_patches", mutates_args=())
def fold_patches(patches: torch.Tensor, height: int, width: int, stride_h: int, stride_w: int) -> torch.Tensor:
    """Sum patches (N, Ho, Wo, kh, kw, C) back into the (N, H, W, C) image they were cut from (col2im, NHWC):
    patch (i, j) covers rows ``stride_h * i ...`` and columns ``stride_w * j ...``; overlaps add up.

    One slice-add per output position. A torch custom op, so that ``torch.compile`` calls it as it is: traced,
    inductor turned the slice-adds into chained full-size scatters, which made a compiled paper-preset encoder
    backward ~0.5 s slower than the eager one.
    """
    n, ho, wo, kh, kw, c = patches.shape
    out = patches.new_zeros(n, height, width, c)
    for i in range(ho):
        for j in range(wo):
            out[:, stride_h * i:stride_h * i + kh, stride_w * j:stride_w * j + kw] += patches[:, i, j]
    return out


@fold_patches.register_fake
def _fold_patches_fake(patches: torch.Tensor, height: int, width: int, stride_h: int, stride_w: int) -> torch.Tensor:
    return patches.new_empty(patches.shape[0], height, width, patches.shape[-1])


class _SmallOutputConv2d(torch.autograd.Function):
    """A valid (unpadded) 2-d convolution as one matmul over explicitly gathered patches (im2col), for convs
    with few output positions; the same maths as ``F.conv2d(x, weight, bias, stride)``.

    With a 2 x 2 output (the encoder's last conv: 6 x 6 in, kernel 4, stride 2) the patch matrix is
    (N * 4, k * k * C): a well-shaped GEMM, where oneDNN's direct convolution runs far below the matmul rate.
    Forward, input gradient and weight gradient are one matmul each; the input gradient scatters the patch
    gradients back with one slice-add per output position. The patch matrix is saved for the weight gradient
    (k^2 / s^2 = 4 times the input's size). Measured on the 2-core AVX-512 Xeon of 2026-12-17 (forward +
    backward, 2 threads): 404 -> 117 ms for the paper preset's 192 -> 384 conv on 1024 images, 24.7 -> 13.7 ms
    for the cpu preset's 64 -> 128 conv on 512. A whole eager ``agent.update`` (interleaved A/B, medians) went
    from 4.36 to 3.85 s in the paper preset; in the cpu preset, where this conv is a small share, it did not
    change within the host's noise (0.459 vs 0.467 s). On the 6 x 6-output conv before it, im2col was about 2x
    slower than oneDNN (its patch copy is large and its GEMM thin), so :class:`ConvEncoder` uses this only for
    outputs of at most 4 positions, and only on the CPU (it was not measured against cuDNN).

    Under bf16 autocast it computes in bf16, as ``F.conv2d`` does there (``custom_fwd`` runs the backward under
    the forward's autocast state). Layouts: x (N, C, H, W) in any memory format (channels_last avoids a copy);
    the output is (N, O, Ho, Wo) with channels_last strides.
    """

    @staticmethod
    @torch.amp.custom_fwd(device_type="cpu")
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,  # type: ignore[override]
                stride: tuple[int, int]) -> torch.Tensor:
        n, c, h, w = x.shape
        o, _, kh, kw = weight.shape
        sh, sw = stride
        ho, wo = (h - kh) // sh + 1, (w - kw) // sw + 1
        if torch.is_autocast_enabled("cpu"):
            dtype = torch.get_autocast_dtype("cpu")
            x, weight = x.to(dtype), weight.to(dtype)
            bias = None if bias is None else bias.to(dtype)
        x_nhwc = x.permute(0, 2, 3, 1)
        patches = torch.stack([x_nhwc[:, sh * i:sh * i + kh, sw * j:sw * j + kw]
                               for i in range(ho) for j in range(wo)], 1).reshape(n * ho * wo, kh * kw * c)
        w_mat = weight.permute(0, 2, 3, 1).reshape(o, kh * kw * c)  # columns ordered (ky, kx, c) like patches
        with torch.autocast("cpu", enabled=False):
            out = patches @ w_mat.t() if bias is None else torch.addmm(bias, patches, w_mat.t())
        ctx.save_for_backward(patches, w_mat)
        ctx.geometry = (n, c, h, w, o, kh, kw, sh, sw, ho, wo)
        ctx.has_bias = bias is not None
        return out.view(n, ho, wo, o).permute(0, 3, 1, 2)

    @staticmethod
    @torch.amp.custom_bwd(device_type="cpu")
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        patches, w_mat = ctx.saved_tensors
        n, c, h, w, o, kh, kw, sh, sw, ho, wo = ctx.geometry
        grad_mat = grad.permute(0, 2, 3, 1).reshape(n * ho * wo, o).to(patches.dtype)
        grad_x = grad_weight = grad_bias = None
        with torch.autocast("cpu", enabled=False):
            if ctx.needs_input_grad[0]:
                grad_patches = (grad_mat @ w_mat).view(n, ho, wo, kh, kw, c)
                grad_x = fold_patches(grad_patches, h, w, sh, sw).permute(0, 3, 1, 2)
            if ctx.needs_input_grad[1]:
                grad_weight = (grad_mat.t() @ patches).view(o, kh, kw, c).permute(0, 3, 1, 2)
            if ctx.has_bias and ctx.needs_input_grad[2]:
                grad_bias = grad_mat.sum(0, dtype=torch.promote_types(grad_mat.dtype, torch.float32))
        return grad_x, grad_weight, grad_bias, None


def small_output_conv2d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                        stride: tuple[int, int]) -> torch.Tensor:
    """``F.conv2d(x, weight, bias, stride)`` (no padding, dilation 1, one group) by im2col + one matmul: faster
    on the CPU for convs with few output positions (see :class:`_SmallOutputConv2d`)."""
    if x.device.type != "cpu":
        raise ValueError(f"small_output_conv2d runs on the CPU, got a tensor on {x.device}")
    return _SmallOutputConv2d.apply(x, weight, bias, tuple(stride))


class ConvEncoder(nn.Module):
    """DreamerV2's image encoder: 4 convs (kernel 4, stride 2, ELU), depth d*(1, 2, 4, 8), flattened.

    For 64 x 64 inputs the output is 8d x 2 x 2 = 32 d features; the size is found
    with a dummy forward pass, never hard coded. On the CPU a conv with at most
    ``SMALL_OUTPUT_POSITIONS`` output positions (the last one, 2 x 2) runs as
    :func:`small_output_conv2d`; the others, and every conv on an accelerator, are ``nn.Conv2d``'s.
    """

    SMALL_OUTPUT_POSITIONS = 4

    def __init__(self, depth: int, image_hw: tuple[int, int] = (64, 64), kernels: tuple[int, ...] = (4, 4, 4, 4)):
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for i, k in enumerate(kernels):
            out_ch = depth * 2**i
            layers += [nn.Conv2d(in_ch, out_ch, k, stride=2), ELU()]
            in_ch = out_ch
        self.net = nn.Sequential(*layers)
        # Per conv (in self.net's order): whether its output is small enough for small_output_conv2d on the CPU.
        self.small_output: list[bool] = []
        with torch.no_grad():
            x = torch.zeros(1, 3, *image_hw)
            for module in self.net:
                x = module(x)
                if isinstance(module, nn.Conv2d):
                    self.small_output.append(x.shape[-2] * x.shape[-1] <= self.SMALL_OUTPUT_POSITIONS)
            self.out_dim = int(x.numel())
        self.to(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """float (N, 3, H, W) -> (N, out_dim)."""
        x, convs = images, iter(self.small_output)
        for module in self.net:
            if isinstance(module, nn.Conv2d) and next(convs) and x.device.type == "cpu":
                x = small_output_conv2d(x, module.weight, module.bias, module.stride)
            else:
                x = module(x)
        return x.flatten(1)


class ConvDecoder(nn.Module):
    """DreamerV2's image decoder: Linear to 32d x 1 x 1, then 4 transposed convs (kernels 5, 5, 6, 6, stride 2)."""

    def __init__(self, in_dim: int, depth: int, image_hw: tuple[int, int] = (64, 64),
                 kernels: tuple[int, ...] = (5, 5, 6, 6)):
        super().__init__()
        self.depth = depth
        self.linear = nn.Linear(in_dim, 32 * depth)
        layers: list[nn.Module] = []
        in_ch = 32 * depth
        for i, k in enumerate(kernels):
            last = i == len(kernels) - 1
            out_ch = 3 if last else depth * 2 ** (len(kernels) - i - 2)
            layers.append(nn.ConvTranspose2d(in_ch, out_ch, k, stride=2))
            if not last:
                layers.append(ELU())
            in_ch = out_ch
        self.net = nn.Sequential(*layers)
        with torch.no_grad():
            out_hw = tuple(self.net(torch.zeros(1, 32 * depth, 1, 1)).shape[-2:])
        if out_hw != tuple(image_hw):
            raise ValueError(f"decoder kernels {kernels} give images {out_hw}, expected {tuple(image_hw)}")
        self.to(memory_format=torch.channels_last)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(N, in_dim) -> image means (N, 3, H, W) in the preprocessed [-0.5, 0.5] scale."""
        x = self.linear(features).reshape(-1, 32 * self.depth, 1, 1)
        return self.net(x.contiguous(memory_format=torch.channels_last))


def full_precision(device_type: str) -> torch.autocast:
    """A context that turns bf16 autocast off on ``device_type`` ("cpu", "cuda"; a tensor's ``device.type``):
    mixed precision's float32 islands (output layers, similarities)."""
    return torch.autocast(device_type, enabled=False)


def cpu_has_native_bf16() -> bool:
    """Whether torch reports AMX tiles or AVX512-BF16 on this CPU: bf16 matmuls run in hardware, faster than
    float32. Without either, oneDNN emulates them: on the 2-core AVX-512 Xeon of 2026-12-17 the 2048^2 bf16
    matmul rate was below the float32 one, and the compiled cpu-preset update took 0.81 s in bf16 against
    0.44 s in float32 (benchmarks/train.py --compile)."""
    return any(getattr(torch.cpu, name, lambda: False)()
               for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


class FloatLinear(nn.Linear):
    """``nn.Linear`` that computes in float32 also under bf16 autocast (``WorldModelConfig.precision``).

    Mixed precision's output layers: logits, reward and continue means, values and the actor's mean and std keep
    float32 resolution (bf16's 8-bit significand resolves about 2.4 decimal digits: a critic value between 8 and
    16 would round to steps of 1/16). Parameters and state_dict keys are those of ``nn.Linear``.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with full_precision(x.device.type):
            return F.linear(x.float(), self.weight, self.bias)


def mlp(in_dim: int, out_dim: int, units: int, layers: int) -> nn.Sequential:
    """``layers`` hidden Linear + ELU layers of width ``units``, then a float32 Linear to ``out_dim``.

    The ELUs save only their output for backward (see :func:`elu`); the output layer is a :class:`FloatLinear`.
    """
    modules: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers):
        modules += [nn.Linear(dim, units), ELU()]
        dim = units
    modules.append(FloatLinear(dim, out_dim))
    return nn.Sequential(*modules)


def check_shape(name: str, tensor: torch.Tensor, expected: tuple[int | None, ...]) -> None:
    """Assert ``tensor.shape`` matches ``expected`` (None = any); the message prints both."""
    shape = tuple(tensor.shape)
    ok = len(shape) == len(expected) and all(e is None or s == e for s, e in zip(shape, expected))
    if not ok:
        raise ValueError(f"{name}: expected shape {expected} (None = any), got {shape}")
