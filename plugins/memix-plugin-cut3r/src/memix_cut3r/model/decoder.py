"""The dual-stream recurrent decoder of CUT3R (methods mixed into the model class).

Per frame, with state S⁰ = S_{t−1} [B, S, D] and image stream
X⁰ = [pose query; decoder_embed(feat_t)] [B, 1+N, D], for l = 1..L (both streams read
layer l−1 of the other one — a parallel dual stream)::

    Sˡ = dec_blocks_state[l−1](Sˡ⁻¹, Xˡ⁻¹, state_pos, img_pos)   # 16 heads in the release
    Xˡ = dec_blocks[l−1](Xˡ⁻¹, Sˡ⁻¹, img_pos, state_pos)         # 12 heads in the release

The candidate state is Ŝ_t = dec_norm_state(S^L); the image stream's last entry is
dec_norm(X^L). The pose token sits at RoPE position (−1, −1).
"""

from __future__ import annotations

import torch
from torch import nn

from .blocks import DecoderBlock, layer_norm
from .config import Cut3rConfig
from .rope import RoPE2D


class DecoderMixin:
    """Builds and runs both decoder streams; expects ``self.config`` and ``self.rope``."""

    config: Cut3rConfig
    rope: RoPE2D

    def _build_image_decoder(self) -> None:
        c = self.config
        self.decoder_embed = nn.Linear(c.enc_embed_dim, c.dec_embed_dim)
        self.dec_blocks = nn.ModuleList(
            [
                DecoderBlock(
                    c.dec_embed_dim, c.dec_num_heads, self.rope, c.mlp_ratio, c.norm_im2_in_dec
                )
                for _ in range(c.dec_depth)
            ]
        )
        self.dec_norm = layer_norm(c.dec_embed_dim)

    def _build_state_decoder(self) -> None:
        c = self.config
        self.register_tokens = nn.Embedding(c.state_size, c.enc_embed_dim)
        self.decoder_embed_state = nn.Linear(c.enc_embed_dim, c.dec_embed_dim)
        self.dec_blocks_state = nn.ModuleList(
            [
                DecoderBlock(
                    c.dec_embed_dim,
                    c.state_dec_num_heads,
                    self.rope,
                    c.mlp_ratio,
                    c.norm_im2_in_dec,
                )
                for _ in range(c.dec_depth)
            ]
        )
        self.dec_norm_state = layer_norm(c.dec_embed_dim)

    def state_positions(self, batch: int, device: torch.device) -> torch.Tensor:
        """State token positions [B, S, 2] int64: '2d' → (j // w, j % w), '1d' → (j, j)."""
        j = torch.arange(self.config.state_size, device=device)
        if self.config.state_pe == "2d":
            w = self.config.state_width
            pos = torch.stack([j // w, j % w], dim=-1)
        else:
            pos = torch.stack([j, j], dim=-1)
        return pos[None].expand(batch, -1, -1).contiguous()

    def _init_state(self, batch: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """Initial state ``decoder_embed_state(register_tokens.weight)`` [B, S, D] and positions."""
        feat = self.register_tokens.weight[None].expand(batch, -1, -1)
        return self.decoder_embed_state(feat), self.state_positions(batch, device)

    def _decoder(
        self,
        f_state: torch.Tensor,
        pos_state: torch.Tensor,
        f_img: torch.Tensor,
        pos_img: torch.Tensor,
        f_pose: torch.Tensor,
        pos_pose: torch.Tensor,
    ) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
        """Run both streams. Returns (states, images), each a tuple of L+1 tensors:
        states = (S_{t−1}, S¹, …, S^{L−1}, dec_norm_state(S^L));
        images = (feat_t [B, N, E], X¹, …, X^{L−1}, dec_norm(X^L)) with the pose token at
        index 0 of every Xˡ."""
        states = [f_state]
        images = [f_img]
        x = torch.cat([f_pose, self.decoder_embed(f_img)], dim=1)
        pos_x = torch.cat([pos_pose, pos_img], dim=1)
        s = f_state
        for blk_state, blk_img in zip(self.dec_blocks_state, self.dec_blocks, strict=True):
            s_new, _ = blk_state(s, x, pos_state, pos_x)
            x, _ = blk_img(x, s, pos_x, pos_state)
            s = s_new
            states.append(s)
            images.append(x)
        states[-1] = self.dec_norm_state(states[-1])
        images[-1] = self.dec_norm(images[-1])
        return tuple(states), tuple(images)

    def _recurrent_rollout(
        self,
        state_feat: torch.Tensor,
        state_pos: torch.Tensor,
        current_feat: torch.Tensor,
        current_pos: torch.Tensor,
        pose_feat: torch.Tensor,
        pose_pos: torch.Tensor,
        init_state_feat: torch.Tensor,
        img_mask: torch.Tensor | None = None,
        reset_mask: torch.Tensor | None = None,
        update: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """One decoder pass: (candidate state Ŝ_t [B, S, D], image-stream tuple).

        Same signature and return convention as the official method; the masks are not
        used here (the commit happens in the caller)."""
        states, dec = self._decoder(
            state_feat, state_pos, current_feat, current_pos, pose_feat, pose_pos
        )
        return states[-1], dec
