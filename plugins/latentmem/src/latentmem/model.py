"""LatentMem: a tiny recurrent 3D reconstruction model with a Perceiver-style latent memory.

Per frame the model

1. encodes the image into patch tokens (``patch_embed`` + position embedding + ``encoder``),
   ``[B, N, E]``, and projects them to the memory width (``token_proj``), ``[B, N, D]``;
2. updates its memory of S latent tokens with ``memory_depth`` :class:`MemoryBlock` s: each
   block *reads* the patch tokens by cross-attention (latents are queries), mixes the latents
   by self-attention, and writes the result through a GRU-like gate;
3. decodes the patch tokens against the **new** memory with :class:`ReadoutBlock` s
   (patch tokens are queries), normalises them (``readout_norm``) and applies a depth/confidence
   head per patch and a pose head on the pooled tokens and memory.

The API is functional: :meth:`LatentMem.forward` takes the memory and returns the new one;
the model stores no recurrent state. Passing ``memory=None`` starts a new stream from the
learned initial latents.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from latentmem.config import LatentMemConfig


@dataclass
class StepOutput:
    """One frame's predictions.

    Attributes:
        depth: [B, H, W] positive depth along the optical axis (arbitrary scale).
        conf: [B, H, W] confidence, ``1 + exp(·)`` so always >= 1.
        cam_to_world: [B, 4, 4] camera-to-world pose (OpenCV camera axes).
    """

    depth: Tensor
    conf: Tensor
    cam_to_world: Tensor


def _mlp(dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))


class MemoryBlock(nn.Module):
    """Read the frame into the latent memory, then mix and gate.

    ``forward(memory [B, S, D], tokens [B, N, D]) -> memory [B, S, D]``.
    """

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.norm_latents = nn.LayerNorm(dim)
        self.norm_tokens = nn.LayerNorm(dim)
        self.cross_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.norm_self = nn.LayerNorm(dim)
        self.self_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.update_gate = nn.Linear(2 * dim, dim)
        self.update_value = nn.Linear(dim, dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = _mlp(dim, 2 * dim)

    def forward(self, memory: Tensor, tokens: Tensor) -> Tensor:
        """Return the updated memory."""
        kv = self.norm_tokens(tokens)
        read, _ = self.cross_attn(self.norm_latents(memory), kv, kv, need_weights=False)
        mixed = self.norm_self(read)
        read = read + self.self_attn(mixed, mixed, mixed, need_weights=False)[0]
        z = torch.sigmoid(self.update_gate(torch.cat([memory, read], dim=-1)))
        memory = (1 - z) * memory + z * torch.tanh(self.update_value(read))
        return memory + self.mlp(self.norm_mlp(memory))


class ReadoutBlock(nn.Module):
    """Let the patch tokens read the memory.

    ``forward(tokens [B, N, D], memory [B, S, D]) -> tokens [B, N, D]``.
    """

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.norm_tokens = nn.LayerNorm(dim)
        self.norm_memory = nn.LayerNorm(dim)
        self.cross_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = _mlp(dim, 2 * dim)

    def forward(self, tokens: Tensor, memory: Tensor) -> Tensor:
        """Return the decoded tokens."""
        m = self.norm_memory(memory)
        tokens = tokens + self.cross_attn(self.norm_tokens(tokens), m, m, need_weights=False)[0]
        return tokens + self.mlp(self.norm_mlp(tokens))


class PatchEncoder(nn.Module):
    """Residual MLP over patch tokens: ``[B, N, E] -> [B, N, E]``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.mlp = _mlp(dim, 2 * dim)
        self.out_norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor) -> Tensor:
        """Encode the tokens."""
        return self.out_norm(x + self.mlp(self.norm(x)))


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Unit quaternions ``[..., 4]`` (w, x, y, z) to rotation matrices ``[..., 3, 3]``."""
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


class LatentMem(nn.Module):
    """The LatentMem model (see the module docstring).

    Args:
        config: sizes; the parameters are initialised from ``config.seed`` without touching
            the global random state.
    """

    def __init__(self, config: LatentMemConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or LatentMemConfig()
        e, d, p = cfg.encoder_dim, cfg.width, cfg.patch_size
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.patch_embed = nn.Conv2d(3, e, kernel_size=p, stride=p)
            self.pos_embed = nn.Parameter(0.1 * torch.randn(1, cfg.num_patches, e))
            self.encoder = PatchEncoder(e)
            self.token_proj = nn.Linear(e, d)
            self.latents = nn.Parameter(0.5 * torch.randn(cfg.num_latents, d))
            self.memory_blocks = nn.ModuleList(
                MemoryBlock(d, cfg.num_heads) for _ in range(cfg.memory_depth)
            )
            self.readout_blocks = nn.ModuleList(
                ReadoutBlock(d, cfg.num_heads) for _ in range(cfg.readout_depth)
            )
            self.readout_norm = nn.LayerNorm(d)
            self.depth_head = nn.Linear(d, 2 * p * p)
            self.pose_head = nn.Linear(2 * d, 7)

    def init_memory(self, batch_size: int) -> Tensor:
        """The memory at the start of a stream, ``[batch_size, S, D]``."""
        return self.latents.unsqueeze(0).expand(batch_size, -1, -1)

    def encode(self, images: Tensor) -> Tensor:
        """Patch tokens of ``images`` [B, 3, H, W] (values in [-1, 1]): ``[B, N, E]``."""
        x = self.patch_embed(images).flatten(2).transpose(1, 2)
        return self.encoder(x + self.pos_embed)

    def forward(self, images: Tensor, memory: Tensor | None = None) -> tuple[StepOutput, Tensor]:
        """Run one frame.

        Args:
            images: [B, 3, H, W] float, values in [-1, 1], H×W = ``config.image_size``.
            memory: [B, S, D] memory returned for the previous frame, or ``None`` to start
                a new stream.

        Returns:
            ``(outputs, new_memory)``; ``new_memory`` [B, S, D] is what to pass next frame.
        """
        cfg = self.config
        b, _, h, w = images.shape
        if (h, w) != cfg.image_size:
            raise ValueError(f"expected images of size {cfg.image_size}, got {(h, w)}")
        if memory is None:
            memory = self.init_memory(b)
        tokens = self.token_proj(self.encode(images))
        for block in self.memory_blocks:
            memory = block(memory, tokens)
        decoded = tokens
        for block in self.readout_blocks:
            decoded = block(decoded, memory)
        decoded = self.readout_norm(decoded)
        return self._heads(decoded, memory, (h, w)), memory

    def _heads(self, decoded: Tensor, memory: Tensor, size: tuple[int, int]) -> StepOutput:
        p = self.config.patch_size
        rows, cols = size[0] // p, size[1] // p
        raw = self.depth_head(decoded)  # [B, N, 2·p·p]
        raw = raw.reshape(-1, rows, cols, 2, p, p).permute(0, 3, 1, 4, 2, 5)
        raw = raw.reshape(-1, 2, size[0], size[1])
        depth = torch.exp(raw[:, 0].clamp(-8.0, 8.0))
        conf = 1.0 + torch.exp(raw[:, 1].clamp(-8.0, 8.0))
        pooled = torch.cat([decoded.mean(dim=1), memory.mean(dim=1)], dim=-1)
        pose = self.pose_head(pooled)
        identity = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=pose.dtype, device=pose.device)
        quat = F.normalize(identity + 0.1 * pose[:, 3:], dim=-1)
        cam_to_world = torch.zeros(pose.shape[0], 4, 4, dtype=pose.dtype, device=pose.device)
        cam_to_world[:, :3, :3] = quaternion_to_matrix(quat)
        cam_to_world[:, :3, 3] = 0.1 * pose[:, :3]
        cam_to_world[:, 3, 3] = 1.0
        return StepOutput(depth=depth, conf=conf, cam_to_world=cam_to_world)
