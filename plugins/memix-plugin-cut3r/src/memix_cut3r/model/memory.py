"""The pose retriever (``LocalMemory``): M memory slots of width 2D read and written by
two DecoderBlocks each, without positions (no RoPE)."""

from __future__ import annotations

import torch
from torch import nn

from .blocks import DecoderBlock


class LocalMemory(nn.Module):
    """Pose memory. ``mem`` [1, M, 2D] is the initial memory; ``masked_token`` [1, 1, D].

    * :meth:`inquire` (ḡ [B, 1, E], mem [B, M, 2D]) → pose query [B, 1, D]
    * :meth:`update_mem` (mem, ḡ, pose-token output [B, 1, D]) → new memory [B, M, 2D]
    """

    def __init__(self, size: int, k_dim: int, v_dim: int, num_heads: int, depth: int = 2):
        super().__init__()
        self.v_dim = v_dim
        self.proj_q = nn.Linear(k_dim, v_dim)
        self.masked_token = nn.Parameter(torch.zeros(1, 1, v_dim))
        self.mem = nn.Parameter(torch.zeros(1, size, 2 * v_dim))
        self.write_blocks = nn.ModuleList(
            [DecoderBlock(2 * v_dim, num_heads, rope=None) for _ in range(depth)]
        )
        self.read_blocks = nn.ModuleList(
            [DecoderBlock(2 * v_dim, num_heads, rope=None) for _ in range(depth)]
        )

    def update_mem(
        self, mem: torch.Tensor, feat_k: torch.Tensor, feat_v: torch.Tensor
    ) -> torch.Tensor:
        feat = torch.cat([self.proj_q(feat_k), feat_v], dim=-1)
        for blk in self.write_blocks:
            mem, _ = blk(mem, feat, None, None)
        return mem

    def inquire(self, query: torch.Tensor, mem: torch.Tensor) -> torch.Tensor:
        x = self.proj_q(query)
        x = torch.cat([x, self.masked_token.expand(x.shape[0], -1, -1)], dim=-1)
        for blk in self.read_blocks:
            x, _ = blk(x, mem, None, None)
        return x[..., -self.v_dim :]
