"""Network building blocks: image preprocessing and random crop, CNN encoder/decoder, MLPs.

Images arrive as uint8 ``(B, T, H, W, 3)`` (env and dataset layout) and leave
:func:`preprocess_images` as float ``(B*T, 3, H, W)`` in [-0.5, 0.5], in
channels_last memory format (which oneDNN convolutions prefer on CPU).
"""

from __future__ import annotations

import torch
from torch import nn


def random_crop_indices(n: int, height: int, width: int, pad_px: int, generator: torch.Generator | None = None,
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Row and column indices (n, H) and (n, W) of a random crop of an edge-padded image.

    Padding by ``pad_px`` with edge replication and cropping an H x W window at a
    random integer offset in [0, 2*pad_px] is the same as indexing the unpadded
    image with ``clamp(arange(H) + offset - pad_px, 0, H - 1)``; that is what is
    returned, so no padded copy is made.
    """
    off_y = torch.randint(0, 2 * pad_px + 1, (n, 1), generator=generator)
    off_x = torch.randint(0, 2 * pad_px + 1, (n, 1), generator=generator)
    rows = (torch.arange(height)[None] + off_y - pad_px).clamp_(0, height - 1)  # (n, H)
    cols = (torch.arange(width)[None] + off_x - pad_px).clamp_(0, width - 1)  # (n, W)
    return rows, cols


def random_crop(images_u8: torch.Tensor, pad_px: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Random crop (DrQ's random shift) of uint8 images (N, H, W, C); each image gets its own offset."""
    if pad_px == 0:
        return images_u8
    n, height, width, _ = images_u8.shape
    rows, cols = random_crop_indices(n, height, width, pad_px, generator)
    batch_idx = torch.arange(n)[:, None, None]
    return images_u8[batch_idx, rows[:, :, None], cols[:, None, :]]  # (N, H, W, C)


def preprocess_images(images_u8: torch.Tensor) -> torch.Tensor:
    """uint8 (N, H, W, 3) -> float (N, 3, H, W) in [-0.5, 0.5], channels_last strides."""
    if images_u8.dtype != torch.uint8 or images_u8.ndim != 4 or images_u8.shape[-1] != 3:
        raise ValueError(f"images must be uint8 (N, H, W, 3), got dtype={images_u8.dtype} shape={tuple(images_u8.shape)}")
    # permute of an NHWC tensor is already channels_last; the float conversion preserves the strides.
    return images_u8.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)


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
            layers += [nn.Conv2d(in_ch, out_ch, k, stride=2), nn.ELU(inplace=True)]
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
                layers.append(nn.ELU(inplace=True))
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


def mlp(in_dim: int, out_dim: int, units: int, layers: int) -> nn.Sequential:
    """``layers`` hidden Linear + ELU layers of width ``units``, then a Linear to ``out_dim``.

    The ELUs work in place (their backward uses their output, and a Linear's
    backward does not need its own output), which saves one activation copy per layer.
    """
    modules: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers):
        modules += [nn.Linear(dim, units), nn.ELU(inplace=True)]
        dim = units
    modules.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*modules)


def check_shape(name: str, tensor: torch.Tensor, expected: tuple[int | None, ...]) -> None:
    """Assert ``tensor.shape`` matches ``expected`` (None = any); the message prints both."""
    shape = tuple(tensor.shape)
    ok = len(shape) == len(expected) and all(e is None or s == e for s, e in zip(shape, expected))
    if not ok:
        raise ValueError(f"{name}: expected shape {expected} (None = any), got {shape}")
