"""Random-shift augmentation (DrQ): each image moves by up to `pad` pixels, with edge
pixels repeated (replicate padding), independently for every image of the batch -- so
every view of every transition gets its own shift."""

from __future__ import annotations

import torch


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """images: [N, C, H, W] (any dtype) -> shifted copy of the same shape and dtype.

    Integer shifts in [-pad, pad]; clamping the source indices is replicate padding. One
    gather over the flattened pixels (faster on CPU than indexing rows and columns).
    """
    if pad == 0:
        return images
    n, channels, height, width = images.shape
    device = images.device
    shifts = torch.randint(0, 2 * pad + 1, (n, 2), device=device, generator=generator) - pad
    rows = (torch.arange(height, device=device) + shifts[:, :1]).clamp_(0, height - 1)  # [N, H]
    cols = (torch.arange(width, device=device) + shifts[:, 1:]).clamp_(0, width - 1)  # [N, W]
    source = (rows[:, :, None] * width + cols[:, None, :]).view(n, 1, height * width)
    flat = images.reshape(n, channels, height * width)
    return flat.gather(2, source.expand(n, channels, height * width)).view(n, channels, height, width)
