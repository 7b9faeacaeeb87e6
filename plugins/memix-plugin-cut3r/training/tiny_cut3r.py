"""The training network: a self-contained CUT3R-architecture module (``train.py`` builds it).

It follows docs/cut3r.md ("Model") exactly in structure and **state-dict key names**, so a
state dict trained here loads into the plugin's faithful implementation
(``memix_cut3r.model``) for the same configuration; ``tests/test_shipped_weights.py``
checks that both compute the same outputs with the shipped weights. Only the parts needed
for image-only streams are exercised (the ray-map encoder exists for key compatibility; the
linear head without the RGB branch is used).

Shapes: B batch, T frames, N = (H/p)(W/p) patch tokens, S state tokens, E encoder width,
D decoder width, M local-memory tokens.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class TinyConfig:
    """Architecture sizes (the fields of CUT3R's config that change parameter shapes)."""

    img_size: tuple[int, int] = (48, 64)
    patch_size: int = 8
    enc_embed_dim: int = 128
    enc_depth: int = 3
    enc_num_heads: int = 4
    dec_embed_dim: int = 128
    dec_depth: int = 4
    dec_num_heads: int = 4
    state_dec_num_heads: int = 4
    state_size: int = 64
    local_mem_size: int = 16
    ray_enc_depth: int = 2
    mlp_ratio: float = 4.0
    rgb_head: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        d["img_size"] = list(self.img_size)
        return d


def rope2d(x: torch.Tensor, pos: torch.Tensor, freq: float = 100.0) -> torch.Tensor:
    """RoPE100 (§1.4): first half of dh rotated by row, second by column, rotate-half pairs.

    x: [B, H, N, dh]; pos: [B, N, 2] int64 (row, col). Angles computed in fp32.
    """
    dh = x.shape[-1]
    m = dh // 2
    inv = freq ** (-torch.arange(0, m // 2, device=x.device, dtype=torch.float32) / (m // 2))
    out = []
    for axis, part in enumerate((x[..., :m], x[..., m:])):
        ang = pos[..., axis].to(torch.float32)[:, None, :, None] * inv  # [B,1,N,m/2]
        cos, sin = ang.cos().to(x.dtype), ang.sin().to(x.dtype)
        u, v = part[..., : m // 2], part[..., m // 2 :]
        out += [u * cos - v * sin, v * cos + u * sin]
    return torch.cat(out, dim=-1)


class Mlp(nn.Module):
    def __init__(self, d: int, hidden: int, out: int | None = None) -> None:
        super().__init__()
        self.fc1 = nn.Linear(d, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, out or d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Attention(nn.Module):
    def __init__(self, d: int, heads: int, use_rope: bool = True) -> None:
        super().__init__()
        self.heads, self.use_rope = heads, use_rope
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        if self.use_rope and pos is not None:
            q, k = rope2d(q, pos), rope2d(k, pos)
        o = F.scaled_dot_product_attention(q, k, v)
        return self.proj(o.transpose(1, 2).reshape(b, n, d))


class CrossAttention(nn.Module):
    def __init__(self, d: int, heads: int, use_rope: bool = True) -> None:
        super().__init__()
        self.heads, self.use_rope = heads, use_rope
        self.projq, self.projk, self.projv = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.proj = nn.Linear(d, d)

    def forward(self, q, k, v, qpos, kpos) -> torch.Tensor:
        b, nq, d = q.shape
        nk, h = k.shape[1], self.heads
        q = self.projq(q).reshape(b, nq, h, d // h).transpose(1, 2)
        k = self.projk(k).reshape(b, nk, h, d // h).transpose(1, 2)
        v = self.projv(v).reshape(b, nk, h, d // h).transpose(1, 2)
        if self.use_rope:
            if qpos is not None:
                q = rope2d(q, qpos)
            if kpos is not None:
                k = rope2d(k, kpos)
        o = F.scaled_dot_product_attention(q, k, v)
        return self.proj(o.transpose(1, 2).reshape(b, nq, d))


def _ln(d: int) -> nn.LayerNorm:
    return nn.LayerNorm(d, eps=1e-6)


class Block(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1, self.attn = _ln(d), Attention(d, heads)
        self.norm2, self.mlp = _ln(d), Mlp(d, int(d * mlp_ratio))

    def forward(self, x, pos):
        x = x + self.attn(self.norm1(x), pos)
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: float, use_rope: bool = True) -> None:
        super().__init__()
        self.norm1, self.attn = _ln(d), Attention(d, heads, use_rope)
        self.cross_attn = CrossAttention(d, heads, use_rope)
        self.norm2, self.norm3 = _ln(d), _ln(d)
        self.mlp = Mlp(d, int(d * mlp_ratio))
        self.norm_y = _ln(d)

    def forward(self, x, y, xpos, ypos):
        x = x + self.attn(self.norm1(x), xpos)
        y_ = self.norm_y(y)
        x = x + self.cross_attn(self.norm2(x), y_, y_, xpos, ypos)
        return x + self.mlp(self.norm3(x))


class ModLN(nn.Module):
    def __init__(self, inner: int, mod: int) -> None:
        super().__init__()
        self.norm = _ln(inner)
        self.mlp = nn.Sequential(nn.SiLU(), nn.Linear(mod, 2 * inner))

    def forward(self, x, c):
        shift, scale = self.mlp(c).chunk(2, dim=-1)
        return self.norm(x) * (1 + scale[:, None]) + shift[:, None]


class ConditionModulationBlock(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1, self.attn = ModLN(d, d), Attention(d, heads)
        self.norm2, self.mlp = ModLN(d, d), Mlp(d, int(d * mlp_ratio))

    def forward(self, x, c, pos):
        x = x + self.attn(self.norm1(x, c), pos)
        return x + self.mlp(self.norm2(x, c))


class PatchEmbed(nn.Module):
    def __init__(self, p: int, cin: int, e: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(cin, e, p, p)

    def forward(self, img: torch.Tensor):
        x = self.proj(img)
        b, _, h, w = x.shape
        rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        pos = torch.stack([rows.flatten(), cols.flatten()], -1).to(img.device)
        return x.flatten(2).transpose(1, 2), pos[None].expand(b, -1, -1)


class PoseDecoder(nn.Module):
    def __init__(self, d: int) -> None:
        super().__init__()
        self.mlp = Mlp(d, 4 * d, 7)

    def forward(self, x):
        return self.mlp(x)


class LinearPts3dPose(nn.Module):
    """§1.5.2. Returns raw [B,4,H,W] self/cross maps and the raw 7-vector pose."""

    def __init__(self, cfg: TinyConfig) -> None:
        super().__init__()
        d, p = cfg.dec_embed_dim, cfg.patch_size
        self.p = p
        self.proj = Mlp(d, 4 * d, 4 * p * p)
        if cfg.rgb_head:
            self.rgb_proj = Mlp(d, 4 * d, 3 * p * p)
        self.pose_head = PoseDecoder(d)
        self.final_transform = nn.ModuleList(
            [ConditionModulationBlock(d, cfg.dec_num_heads, cfg.mlp_ratio) for _ in range(2)]
        )
        self.cross_proj = Mlp(d, 4 * d, 4 * p * p)

    def _shuffle(self, feat: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
        h, w = hw[0] // self.p, hw[1] // self.p
        return F.pixel_shuffle(feat.transpose(1, 2).reshape(feat.shape[0], -1, h, w), self.p)

    def forward(self, tokens_with_pose: torch.Tensor, hw: tuple[int, int], pos: torch.Tensor):
        pose_tok, tokens = tokens_with_pose[:, 0], tokens_with_pose[:, 1:]
        pose = self.pose_head(pose_tok)
        cross = tokens
        for blk in self.final_transform:
            cross = blk(cross, pose_tok, pos)
        return self._shuffle(self.proj(tokens), hw), self._shuffle(self.cross_proj(cross), hw), pose


class LocalMemory(nn.Module):
    """§1.8 pose retriever."""

    def __init__(self, cfg: TinyConfig) -> None:
        super().__init__()
        d, m = cfg.dec_embed_dim, cfg.local_mem_size
        self.masked_token = nn.Parameter(torch.randn(1, 1, d) * 0.2)
        self.mem = nn.Parameter(torch.randn(1, m, 2 * d) * 0.2)
        self.proj_q = nn.Linear(cfg.enc_embed_dim, d)
        mk = lambda: DecoderBlock(2 * d, cfg.dec_num_heads, cfg.mlp_ratio, use_rope=False)  # noqa: E731
        self.write_blocks = nn.ModuleList([mk() for _ in range(2)])
        self.read_blocks = nn.ModuleList([mk() for _ in range(2)])

    def inquire(self, g: torch.Tensor, mem: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.proj_q(g), self.masked_token.expand(g.shape[0], 1, -1)], -1)
        for blk in self.read_blocks:
            x = blk(x, mem, None, None)
        return x[..., -self.masked_token.shape[-1] :]

    def update_mem(self, mem: torch.Tensor, g: torch.Tensor, p_out: torch.Tensor) -> torch.Tensor:
        f = torch.cat([self.proj_q(g), p_out], -1)
        for blk in self.write_blocks:
            mem = blk(mem, f, None, None)
        return mem


class TinyCUT3R(nn.Module):
    """ARCroco3DStereo structure (§1.2) with pose head, linear head, 2d state positions."""

    def __init__(self, cfg: TinyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        e, d, p = cfg.enc_embed_dim, cfg.dec_embed_dim, cfg.patch_size
        self.pose_token = nn.Parameter(torch.randn(1, 1, d) * 0.2)
        self.masked_img_token = nn.Parameter(torch.randn(1, e) * 0.2)
        self.masked_ray_map_token = nn.Parameter(torch.randn(1, e) * 0.2)
        self.patch_embed = PatchEmbed(p, 3, e)
        self.patch_embed_ray_map = PatchEmbed(p, 6, e)
        self.enc_blocks = nn.ModuleList(
            [Block(e, cfg.enc_num_heads, cfg.mlp_ratio) for _ in range(cfg.enc_depth)]
        )
        self.enc_norm = _ln(e)
        self.decoder_embed = nn.Linear(e, d)
        self.dec_blocks = nn.ModuleList(
            [DecoderBlock(d, cfg.dec_num_heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)]
        )
        self.dec_norm = _ln(d)
        self.enc_blocks_ray_map = nn.ModuleList(
            [Block(e, 16, cfg.mlp_ratio) for _ in range(cfg.ray_enc_depth)]
        )
        self.enc_norm_ray_map = _ln(e)
        self.pose_retriever = LocalMemory(cfg)
        self.register_tokens = nn.Embedding(cfg.state_size, e)
        self.decoder_embed_state = nn.Linear(e, d)
        self.dec_blocks_state = nn.ModuleList(
            [DecoderBlock(d, cfg.state_dec_num_heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)]
        )
        self.dec_norm_state = _ln(d)
        self.downstream_head = LinearPts3dPose(cfg)
        s = cfg.state_size
        w = int(s**0.5)
        w += w % 2
        j = torch.arange(s)
        self.register_buffer("state_pos", torch.stack([j // w, j % w], -1), persistent=False)
        self.apply(_init)

    def encode(self, img: torch.Tensor):
        """img [B,3,H,W] in [-1,1] → (feat [B,N,E], pos [B,N,2])."""
        x, pos = self.patch_embed(img)
        for blk in self.enc_blocks:
            x = blk(x, pos)
        return self.enc_norm(x), pos

    def init_state(self, b: int):
        s = self.decoder_embed_state(self.register_tokens.weight)[None].expand(b, -1, -1)
        return s, self.pose_retriever.mem.expand(b, -1, -1)

    def decode(self, state, feat, pos, pose_q):
        """One dual-stream pass (§3.4 step 4). Returns (Ŝ_t, LN(X^L) with pose token)."""
        b = feat.shape[0]
        spos = self.state_pos[None].expand(b, -1, -1)
        ipos = torch.cat([torch.full((b, 1, 2), -1, dtype=pos.dtype, device=pos.device), pos], 1)
        x = torch.cat([pose_q, self.decoder_embed(feat)], 1)
        s = state
        for blk_s, blk_i in zip(self.dec_blocks_state, self.dec_blocks):
            s, x = blk_s(s, x, spos, ipos), blk_i(x, s, ipos, spos)
        return self.dec_norm_state(s), self.dec_norm(x)


def _init(m: nn.Module) -> None:
    if isinstance(m, nn.Linear):
        nn.init.xavier_uniform_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
