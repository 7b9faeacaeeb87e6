"""Patch embedding (``PatchEmbedDust3R``): a stride-16 convolution and patch positions."""

from __future__ import annotations

import torch
from torch import nn


def patch_positions(batch: int, h: int, w: int, device: torch.device) -> torch.Tensor:
    """(row, col) of every patch in row-major token order, [B, h·w, 2] int64."""
    pos = torch.cartesian_prod(torch.arange(h, device=device), torch.arange(w, device=device))
    return pos.view(1, h * w, 2).expand(batch, -1, 2).clone()


class PatchEmbed(nn.Module):
    """Conv2d(in_chans → E, kernel = stride = patch_size); no norm (the official norm is Identity).

    ``forward(x [B, C, H, W]) -> (tokens [B, N, E], pos [B, N, 2])`` with N = (H/16)(W/16).
    """

    def __init__(self, patch_size: int, in_chans: int, embed_dim: int):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, _, H, W = x.shape
        p = self.patch_size
        if H % p or W % p:
            raise ValueError(f"image size {H}x{W} (HxW) is not a multiple of the patch size {p}")
        x = self.proj(x)
        pos = patch_positions(B, x.shape[2], x.shape[3], x.device)
        return x.flatten(2).transpose(1, 2), pos
