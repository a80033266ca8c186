"""Random-shift augmentation (DrQ): each image moves by up to `pad` pixels, with edge
pixels repeated (replicate padding), independently for every image of the batch -- so
every view of every transition gets its own shift."""

from __future__ import annotations

import torch


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """images: [N, C, H, W] (any dtype) -> shifted copy of the same shape, channels-last in
    memory. Integer shifts in [-pad, pad]; clamping the indices is replicate padding."""
    if pad == 0:
        return images
    n, _, height, width = images.shape
    device = images.device
    shifts = torch.randint(0, 2 * pad + 1, (n, 2), device=device, generator=generator) - pad
    rows = (torch.arange(height, device=device) + shifts[:, :1]).clamp_(0, height - 1)  # [N, H]
    cols = (torch.arange(width, device=device) + shifts[:, 1:]).clamp_(0, width - 1)  # [N, W]
    batch = torch.arange(n, device=device)[:, None, None]
    # Advanced indices around a slice put the indexed dims first: [N, H, W, C].
    shifted = images[batch, :, rows[:, :, None], cols[:, None, :]]
    return shifted.permute(0, 3, 1, 2)
