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

Speed: the cos and sin tables of a position set are built once and kept (a handful of
position sets recur every frame: the image patches, the image stream with the pose token,
the state tokens), and the rotation of both halves is one pass over the head vectors:
``t·cos + swap(t)·sin±``, where ``swap`` exchanges the two quarters of each half and sin±
is sin with the sign of ``rotate_half`` folded in. Negating a factor negates a rounded
product exactly, so every output is bit-identical to the per-half formula.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn

_TABLES_KEPT = 16


class RoPE2D(nn.Module):
    """Stateless 2D RoPE; no parameters or buffers (only a cache of cos/sin tables).

    Args:
        freq: the base (100 for ``pos_embed='RoPE100'``).
    """

    def __init__(self, freq: float = 100.0) -> None:
        super().__init__()
        self.base = float(freq)
        self._inv_freq: dict[tuple[int, torch.device], torch.Tensor] = {}
        # (dtype, device, d_h, positions shape) -> [(positions copy, cos, signed sin)], LRU
        self._tables: OrderedDict[tuple, list[tuple[torch.Tensor, ...]]] = OrderedDict()

    def inv_freq(self, half_dim: int, device: torch.device) -> torch.Tensor:
        """``1 / base^(arange(0, m, 2) / m)`` in float32 for a half of width m."""
        key = (half_dim, device)
        if key not in self._inv_freq:
            exps = torch.arange(0, half_dim, 2, device=device).float() / half_dim
            self._inv_freq[key] = 1.0 / (self.base**exps)
        return self._inv_freq[key]

    def _half_tables(
        self, pos1d: torch.Tensor, half: int, device: torch.device, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # pos1d [B, N] int64 -> cos, sin [B, 1, N, m] (float32 product, then rounded to dtype)
        ang = pos1d.to(torch.float32)[..., None] * self.inv_freq(half, device)
        ang = torch.cat((ang, ang), dim=-1).to(dtype)[:, None]
        return ang.cos(), ang.sin()

    def tables(
        self, positions: torch.Tensor, head_dim: int, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(cos, sin±) [B, 1, N, d_h] in ``dtype`` for ``positions`` [B, N, 2] (cached).

        cos is the row table on the first half and the column table on the second; sin± is
        sin with the first quarter of each half negated (the sign of ``rotate_half``).
        """
        key = (dtype, positions.device, head_dim, tuple(positions.shape))
        entries = self._tables.get(key)
        if entries is not None:
            self._tables.move_to_end(key)
            for pos, cos, ssin in entries:
                if torch.equal(pos, positions):
                    return cos, ssin
        half = head_dim // 2
        cy, sy = self._half_tables(positions[:, :, 0], half, positions.device, dtype)
        cx, sx = self._half_tables(positions[:, :, 1], half, positions.device, dtype)
        q = half // 2
        cos = torch.cat((cy, cx), dim=-1)
        ssin = torch.cat((-sy[..., :q], sy[..., q:], -sx[..., :q], sx[..., q:]), dim=-1)
        entry = (positions.detach().clone(), cos, ssin)
        if entries is None:
            self._tables[key] = [entry]
            while len(self._tables) > _TABLES_KEPT:
                self._tables.popitem(last=False)
        else:
            entries.append(entry)
            del entries[:-_TABLES_KEPT]
        return cos, ssin

    @staticmethod
    def _swap_quarters(t: torch.Tensor) -> torch.Tensor:
        """[a, b | c, d] -> [b, a | d, c] on the last axis (four equal quarters)."""
        q = t.shape[-1] // 4
        return t.unflatten(-1, (2, 2, q)).flip(-2).flatten(-3)

    def forward(
        self, tokens: torch.Tensor, positions: torch.Tensor, dtype: torch.dtype = torch.float32
    ) -> torch.Tensor:
        """Rotate ``tokens`` [B, H, N, d_h] by ``positions`` [B, N, 2] (row, col), int64.

        Returns a contiguous tensor of the input dtype.
        """
        if tokens.shape[-1] % 4:
            raise ValueError(f"RoPE2D needs a head width divisible by 4, got {tokens.shape[-1]}")
        in_dtype = tokens.dtype
        # contiguous like the per-half formula's result, so later matmuls sum in the same order
        t = tokens.to(dtype).contiguous()
        cos, ssin = self.tables(positions, t.shape[-1], dtype)
        return (t * cos + self._swap_quarters(t) * ssin).to(in_dtype)
