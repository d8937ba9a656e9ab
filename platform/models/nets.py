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


class ConvEncoder(nn.Module):
    """DreamerV2's image encoder: 4 convs (kernel 4, stride 2, ELU), depth d*(1, 2, 4, 8), flattened.

    For 64 x 64 inputs the output is 8d x 2 x 2 = 32 d features; the size is found
    with a dummy forward pass, never hard coded.
    """

    def __init__(self, depth: int, image_hw: tuple[int, int] = (64, 64), kernels: tuple[int, ...] = (4, 4, 4, 4)):
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for i, k in enumerate(kernels):
            out_ch = depth * 2**i
            layers += [nn.Conv2d(in_ch, out_ch, k, stride=2), ELU()]
            in_ch = out_ch
        self.net = nn.Sequential(*layers)
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, 3, *image_hw)).numel())
        self.to(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """float (N, 3, H, W) -> (N, out_dim)."""
        return self.net(images).flatten(1)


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
