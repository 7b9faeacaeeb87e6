"""Image and ray-map encoders of CUT3R (methods mixed into the model class).

Image: ``patch_embed`` → ``enc_depth`` ViT blocks (RoPE; q/k precision from the config)
→ ``enc_norm``. Ray map: ``patch_embed_ray_map`` → ``ray_enc_depth`` blocks (16 heads)
→ ``enc_norm_ray_map``. Both give tokens [B, N, E] and positions [B, N, 2].
"""

from __future__ import annotations

import torch
from torch import nn

from .blocks import Block, layer_norm
from .config import Cut3rConfig
from .patch_embed import PatchEmbed
from .rope import RoPE2D


class EncoderMixin:
    """Builds and runs the encoders; expects ``self.config`` and ``self.rope``."""

    config: Cut3rConfig
    rope: RoPE2D

    def _build_image_encoder(self) -> None:
        c = self.config
        self.patch_embed = PatchEmbed(c.patch_size, 3, c.enc_embed_dim)
        self.patch_embed_ray_map = PatchEmbed(c.patch_size, 6, c.enc_embed_dim)
        dtype = torch.float16 if c.encoder_rope_dtype == "float16" else torch.float32
        self.enc_blocks = nn.ModuleList(
            [
                Block(c.enc_embed_dim, c.enc_num_heads, self.rope, c.mlp_ratio, rope_dtype=dtype)
                for _ in range(c.enc_depth)
            ]
        )
        self.enc_norm = layer_norm(c.enc_embed_dim)

    def _build_ray_encoder(self) -> None:
        c = self.config
        self.enc_blocks_ray_map = nn.ModuleList(
            [Block(c.enc_embed_dim, 16, self.rope, 4.0) for _ in range(c.ray_enc_depth)]
        )
        self.enc_norm_ray_map = layer_norm(c.enc_embed_dim)

    def set_encoder_rope_dtype(self, dtype: str) -> None:
        """Switch the image encoder's q/k RoPE precision ('float16' official, 'float32' MeMix)."""
        if dtype not in ("float16", "float32"):
            raise ValueError(f"encoder_rope_dtype must be 'float16' or 'float32', got {dtype!r}")
        t = torch.float16 if dtype == "float16" else torch.float32
        for blk in self.enc_blocks:
            blk.attn.rope_dtype = t
        self.config = self.config.with_options(encoder_rope_dtype=dtype)

    def _encode_image(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image [B, 3, H, W] in [−1, 1] → (tokens [B, N, E], pos [B, N, 2])."""
        x, pos = self.patch_embed(image)
        for blk in self.enc_blocks:
            x = blk(x, pos)
        return self.enc_norm(x), pos

    def _encode_ray_map(self, ray_map: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ray_map [B, 6, H, W] → (tokens [B, N, E], pos [B, N, 2])."""
        x, pos = self.patch_embed_ray_map(ray_map)
        for blk in self.enc_blocks_ray_map:
            x = blk(x, pos)
        return self.enc_norm_ray_map(x), pos

    def encode_view(self, view: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-frame encoding of one view (the official streaming path).

        Items with an image use the image features, items with a ray map the ray features,
        items with both their sum. ``ray_map`` ([B, H, W, 6]) is read only where
        ``ray_mask`` is True (the demos pass NaN placeholders).
        """
        img = view["img"]
        B = img.shape[0]
        img_mask = _mask(view.get("img_mask"), B, True, img.device)
        ray_mask = _mask(view.get("ray_mask"), B, False, img.device)
        if not bool((img_mask | ray_mask).all()):
            bad = (~(img_mask | ray_mask)).nonzero().flatten().tolist()
            raise ValueError(f"batch items {bad} have neither an image nor a ray map")
        feat = pos = None
        if bool(img_mask.all()):
            feat, pos = self._encode_image(img)
        elif bool(img_mask.any()):
            f, p = self._encode_image(img[img_mask])
            feat = f.new_zeros(B, *f.shape[1:])
            pos = p.new_zeros(B, *p.shape[1:])
            feat[img_mask], pos[img_mask] = f, p
        if bool(ray_mask.any()):
            rays = view["ray_map"][ray_mask].permute(0, 3, 1, 2)
            f, p = self._encode_ray_map(rays)
            if feat is None and bool(ray_mask.all()):
                feat, pos = f, p
            else:
                if feat is None:
                    feat, pos = f.new_zeros(B, *f.shape[1:]), p.new_zeros(B, *p.shape[1:])
                feat = feat.clone()
                feat[ray_mask] = feat[ray_mask] + f
                only_ray = ray_mask & ~img_mask
                pos[only_ray] = p[only_ray[ray_mask]]
        assert feat is not None and pos is not None
        return feat, pos


def _mask(value, batch: int, default: bool, device: torch.device) -> torch.Tensor:
    if value is None:
        return torch.full((batch,), default, dtype=torch.bool, device=device)
    t = torch.as_tensor(value, device=device).reshape(-1).to(torch.bool)
    if t.numel() == 1 and batch > 1:
        t = t.expand(batch)
    if t.numel() != batch:
        raise ValueError(f"mask of {t.numel()} items for a batch of {batch}")
    return t
