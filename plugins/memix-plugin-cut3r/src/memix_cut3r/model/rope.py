"""2D rotary position embedding (CroCo ``RoPE2D``), with selectable q/k precision.

A head vector of width d_h is split in two halves: the first half is rotated by the row
position ``pos[..., 0]``, the second by the column ``pos[..., 1]``. Within a half of width
m = d_h/2, element i is paired with element i + m/2 ("rotate half") and rotated by
θ_i = p · base^(−2i/m). Angles are computed directly from the integer positions, so the
pose token's position (−1, −1) works (the official CUDA kernel's semantics).

Precision (``dtype``):
* ``float32``: every operation in float32 (the official decoder; MeMix's encoder).
* ``float16``: the official CUT3R image-encoder path: q/k are cast to float16, angles
  ``pos·inv_freq`` (float32) are rounded to float16, cos/sin are taken of the float16
  angles in float16, and ``t·cos + rotate_half(t)·sin`` is evaluated in float16; the result
  is cast back to the input dtype.
"""

from __future__ import annotations

import torch
from torch import nn


class RoPE2D(nn.Module):
    """Stateless 2D RoPE; no parameters or buffers.

    Args:
        freq: the base (100 for ``pos_embed='RoPE100'``).
    """

    def __init__(self, freq: float = 100.0) -> None:
        super().__init__()
        self.base = float(freq)
        self._inv_freq: dict[tuple[int, torch.device], torch.Tensor] = {}

    def inv_freq(self, half_dim: int, device: torch.device) -> torch.Tensor:
        """``1 / base^(arange(0, m, 2) / m)`` in float32 for a half of width m."""
        key = (half_dim, device)
        if key not in self._inv_freq:
            exps = torch.arange(0, half_dim, 2, device=device).float() / half_dim
            self._inv_freq[key] = 1.0 / (self.base**exps)
        return self._inv_freq[key]

    @staticmethod
    def _rotate_half(x: torch.Tensor) -> torch.Tensor:
        x1, x2 = x[..., : x.shape[-1] // 2], x[..., x.shape[-1] // 2 :]
        return torch.cat((-x2, x1), dim=-1)

    def _rope1d(
        self, t: torch.Tensor, pos1d: torch.Tensor, inv_freq: torch.Tensor, dtype: torch.dtype
    ) -> torch.Tensor:
        # pos1d [B, N] int64 -> angles [B, 1, N, m] (float32 product, then rounded to dtype)
        ang = pos1d.to(torch.float32)[..., None] * inv_freq
        ang = torch.cat((ang, ang), dim=-1).to(dtype)[:, None]
        return t * ang.cos() + self._rotate_half(t) * ang.sin()

    def forward(
        self, tokens: torch.Tensor, positions: torch.Tensor, dtype: torch.dtype = torch.float32
    ) -> torch.Tensor:
        """Rotate ``tokens`` [B, H, N, d_h] by ``positions`` [B, N, 2] (row, col), int64.

        Returns a tensor of the input dtype.
        """
        if tokens.shape[-1] % 4:
            raise ValueError(f"RoPE2D needs a head width divisible by 4, got {tokens.shape[-1]}")
        in_dtype = tokens.dtype
        t = tokens.to(dtype)
        half = t.shape[-1] // 2
        inv_freq = self.inv_freq(half, t.device)
        y, x = t.chunk(2, dim=-1)
        y = self._rope1d(y, positions[:, :, 0], inv_freq, dtype)
        x = self._rope1d(x, positions[:, :, 1], inv_freq, dtype)
        return torch.cat((y, x), dim=-1).to(in_dtype)
