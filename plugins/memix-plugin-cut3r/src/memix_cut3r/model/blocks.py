"""Transformer blocks of CUT3R (CroCo / DUSt3R layout; state-dict names as upstream).

Shapes: x [B, N, C] tokens, pos [B, N, 2] int64 (row, col) RoPE positions; heads H,
head width d_h = C / H. Every attention goes through ``F.scaled_dot_product_attention``
with ``scale = d_h ** -0.5`` and no mask. Inference only (no dropout / drop-path).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .rope import RoPE2D

LN_EPS = 1e-6


def layer_norm(dim: int) -> nn.LayerNorm:
    """Every LayerNorm of CUT3R has eps = 1e-6."""
    return nn.LayerNorm(dim, eps=LN_EPS)


class Mlp(nn.Module):
    """fc1 → exact (erf) GELU → fc2."""

    def __init__(self, in_features: int, hidden_features: int, out_features: int | None = None):
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden_features)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_features, out_features or in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Attention(nn.Module):
    """Self-attention; qkv features ordered (q|k|v, head, channel); RoPE on q and k.

    Args:
        rope_dtype: precision of the q/k rotation (float16 in the official CUT3R encoder,
            float32 everywhere else).
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        rope: RoPE2D | None,
        qkv_bias: bool = True,
        rope_dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        self.num_heads = num_heads
        self.scale = (dim // num_heads) ** -0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope
        self.rope_dtype = rope_dtype

    def forward(self, x: torch.Tensor, xpos: torch.Tensor | None) -> torch.Tensor:
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, C // self.num_heads).transpose(1, 3)
        q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
        if self.rope is not None:
            q = self.rope(q, xpos, self.rope_dtype)
            k = self.rope(k, xpos, self.rope_dtype)
        out = F.scaled_dot_product_attention(q, k, v, scale=self.scale)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class CrossAttention(nn.Module):
    """Cross-attention of ``query`` tokens on ``key``/``value`` tokens; RoPE (float32) on
    q with ``qpos`` and on k with ``kpos`` when those are given."""

    def __init__(self, dim: int, num_heads: int, rope: RoPE2D | None, qkv_bias: bool = True):
        super().__init__()
        self.num_heads = num_heads
        self.scale = (dim // num_heads) ** -0.5
        self.projq = nn.Linear(dim, dim, bias=qkv_bias)
        self.projk = nn.Linear(dim, dim, bias=qkv_bias)
        self.projv = nn.Linear(dim, dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        qpos: torch.Tensor | None,
        kpos: torch.Tensor | None,
    ) -> torch.Tensor:
        B, Nq, C = query.shape
        H = self.num_heads
        q = self.projq(query).reshape(B, Nq, H, C // H).permute(0, 2, 1, 3)
        k = self.projk(key).reshape(B, key.shape[1], H, C // H).permute(0, 2, 1, 3)
        v = self.projv(value).reshape(B, value.shape[1], H, C // H).permute(0, 2, 1, 3)
        if self.rope is not None:
            if qpos is not None:
                q = self.rope(q, qpos)
            if kpos is not None:
                k = self.rope(k, kpos)
        out = F.scaled_dot_product_attention(q, k, v, scale=self.scale)
        return self.proj(out.transpose(1, 2).reshape(B, Nq, C))


class Block(nn.Module):
    """Pre-norm ViT block: x += attn(norm1 x); x += mlp(norm2 x)."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        rope: RoPE2D | None,
        mlp_ratio: float = 4.0,
        rope_dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        self.norm1 = layer_norm(dim)
        self.attn = Attention(dim, num_heads, rope, qkv_bias=True, rope_dtype=rope_dtype)
        self.norm2 = layer_norm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, xpos: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), xpos)
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    """Decoder block: self-attention, cross-attention on ``norm_y(y)``, MLP.

    ``forward(x, y, xpos, ypos) -> (x', y)``; y is returned unchanged.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        rope: RoPE2D | None,
        mlp_ratio: float = 4.0,
        norm_mem: bool = True,
    ):
        super().__init__()
        self.norm1 = layer_norm(dim)
        self.attn = Attention(dim, num_heads, rope, qkv_bias=True)
        self.cross_attn = CrossAttention(dim, num_heads, rope, qkv_bias=True)
        self.norm2 = layer_norm(dim)
        self.norm3 = layer_norm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.norm_y = layer_norm(dim) if norm_mem else nn.Identity()

    def forward(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        xpos: torch.Tensor | None,
        ypos: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = x + self.attn(self.norm1(x), xpos)
        y_ = self.norm_y(y)
        x = x + self.cross_attn(self.norm2(x), y_, y_, xpos, ypos)
        x = x + self.mlp(self.norm3(x))
        return x, y


class ModLN(nn.Module):
    """adaLN: ``norm(x) * (1 + scale) + shift`` with (shift, scale) = chunk(mlp(c), 2)."""

    def __init__(self, inner_dim: int, mod_dim: int):
        super().__init__()
        self.norm = layer_norm(inner_dim)
        self.mlp = nn.Sequential(nn.SiLU(), nn.Linear(mod_dim, inner_dim * 2))

    def forward(self, x: torch.Tensor, mod: torch.Tensor) -> torch.Tensor:
        shift, scale = self.mlp(mod).chunk(2, dim=-1)
        return self.norm(x) * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class ConditionModulationBlock(nn.Module):
    """Self-attention block whose norms are modulated by a condition vector [B, C]."""

    def __init__(self, dim: int, num_heads: int, rope: RoPE2D | None, mlp_ratio: float = 4.0):
        super().__init__()
        self.norm1 = ModLN(dim, dim)
        self.attn = Attention(dim, num_heads, rope, qkv_bias=True)
        self.norm2 = ModLN(dim, dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, mod: torch.Tensor, xpos: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x, mod), xpos)
        return x + self.mlp(self.norm2(x, mod))
