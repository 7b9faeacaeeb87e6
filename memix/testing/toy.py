"""A tiny CPU recurrent model shaped like CUT3R (written with no knowledge of memix).

Per frame (docs/cut3r.md "Model", miniaturised):

1. ``encode``: patch embedding + learned positions → one transformer block → ``enc_norm``,
   giving ``feat`` [B, N, E].
2. Pose query: the learned ``pose_token`` on a first frame, else a small retriever reads the
   pose memory ``mem`` [B, 1, D].
3. ``_decoder``: ``X⁰ = [pose, decoder_embed(feat)]`` [B, 1+N, D]; for every layer the state
   block (self-attention, then cross-attention to the image stream, pose token first) and the
   image block (self-attention, cross-attention to the previous-layer state) both read the
   previous layer's outputs; the last state output goes through ``dec_norm_state``, the last
   image output through ``dec_norm``.
4. ``_recurrent_rollout`` returns ``(candidate_state, decoder_outputs)``.
5. Heads read the decoder's image stream (depth, confidence, camera pose); the state is not
   read by the heads.
6. Commit: ``m = img_mask & update``; ``S_t = Ŝ_t·m + S_{t−1}·(1−m)``, same for the pose memory;
   then ``reset`` blends back to the initial state.

All attention uses ``torch.nn.functional.scaled_dot_product_attention``. Everything is float32
and deterministic on the CPU for a fixed seed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["CONFIGS", "ToyConfig", "ToyRecurrentModel", "ToyStreamState"]


@dataclass(frozen=True)
class ToyConfig:
    """Sizes of a :class:`ToyRecurrentModel`.

    Attributes:
        img_size: (H, W) input resolution in pixels.
        patch: patch size in pixels (N = H·W / patch²).
        enc_dim / enc_heads: encoder width E and heads.
        dec_dim / dec_heads / dec_depth: decoder width D, heads, number of layers L.
        state_grid: (rows, cols) of the S = rows·cols state tokens (row-major).
        mlp_ratio: hidden width of every MLP relative to its input.
        focal: pinhole focal length in pixels used to lift depth to points.
        seed: parameter initialisation seed.
    """

    img_size: tuple[int, int] = (16, 16)
    patch: int = 4
    enc_dim: int = 32
    enc_heads: int = 2
    dec_dim: int = 24
    dec_heads: int = 2
    dec_depth: int = 3
    state_grid: tuple[int, int] = (3, 4)
    mlp_ratio: int = 2
    focal: float = 16.0
    seed: int = 0

    @property
    def num_state_tokens(self) -> int:
        return self.state_grid[0] * self.state_grid[1]

    @property
    def num_patches(self) -> int:
        return (self.img_size[0] // self.patch) * (self.img_size[1] // self.patch)


CONFIGS: dict[str, ToyConfig] = {
    "toy-tiny": ToyConfig(),
    "toy-small": ToyConfig(
        img_size=(32, 32), enc_dim=48, dec_dim=32, dec_heads=4, dec_depth=4, state_grid=(4, 8)
    ),
}


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, n, d = x.shape
        h = self.heads
        qkv = self.qkv(x).reshape(b, n, 3, h, d // h).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        out = F.scaled_dot_product_attention(q, k, v, scale=(d // h) ** -0.5)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class CrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.projq = nn.Linear(dim, dim)
        self.projk = nn.Linear(dim, dim)
        self.projv = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, query: Tensor, key: Tensor, value: Tensor) -> Tensor:
        b, n, d = query.shape
        h = self.heads

        def split(t: Tensor) -> Tensor:
            return t.reshape(b, t.shape[1], h, d // h).transpose(1, 2)

        q, k, v = split(self.projq(query)), split(self.projk(key)), split(self.projv(value))
        out = F.scaled_dot_product_attention(q, k, v)  # default scale d_h ** -0.5
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, dim * mlp_ratio)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    """``x += attn(norm1 x); x += cross_attn(norm2 x, norm_y y); x += mlp(norm3 x)``."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.norm_y = nn.LayerNorm(dim)
        self.cross_attn = CrossAttention(dim, heads)
        self.norm3 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, dim * mlp_ratio)

    def forward(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        x = x + self.attn(self.norm1(x))
        y_ = self.norm_y(y)
        x = x + self.cross_attn(self.norm2(x), y_, y_)
        x = x + self.mlp(self.norm3(x))
        return x, y


@dataclass
class ToyStreamState:
    """The recurrent state of a stream: ``state_feat`` [B, S, D], pose memory ``mem`` [B, 1, D],
    their initial values, and ``frame`` (frames since the stream started or was reset)."""

    state_feat: Tensor
    mem: Tensor
    init_state_feat: Tensor
    init_mem: Tensor
    frame: int = 0


def _quat_to_rot(q: Tensor) -> Tensor:
    """Unit quaternion (w, x, y, z) [B, 4] → rotation matrix [B, 3, 3]."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)  # fmt: skip


class ToyRecurrentModel(nn.Module):
    """Tiny CUT3R-shaped streaming reconstructor; see the module docstring."""

    def __init__(self, config: ToyConfig | str = "toy-tiny") -> None:
        super().__init__()
        cfg = CONFIGS[config] if isinstance(config, str) else config
        self.config = cfg
        gen = torch.Generator().manual_seed(cfg.seed)
        e, d, p = cfg.enc_dim, cfg.dec_dim, cfg.patch
        self.patch_embed = nn.Conv2d(3, e, p, stride=p)
        self.enc_pos = nn.Parameter(torch.zeros(1, cfg.num_patches, e))
        self.enc_blocks = nn.ModuleList([EncoderBlock(e, cfg.enc_heads, cfg.mlp_ratio)])
        self.enc_norm = nn.LayerNorm(e)
        self.decoder_embed = nn.Linear(e, d)
        self.register_tokens = nn.Embedding(cfg.num_state_tokens, d)
        self.decoder_embed_state = nn.Linear(d, d)
        self.pose_token = nn.Parameter(torch.zeros(1, 1, d))
        self.mem_init = nn.Parameter(torch.zeros(1, 1, d))
        self.pose_query = nn.Linear(e + d, d)
        self.mem_update = nn.Linear(2 * d, d)
        self.dec_blocks_state = nn.ModuleList(
            DecoderBlock(d, cfg.dec_heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)
        )
        self.dec_blocks = nn.ModuleList(
            DecoderBlock(d, cfg.dec_heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)
        )
        self.dec_norm_state = nn.LayerNorm(d)
        self.dec_norm = nn.LayerNorm(d)
        self.depth_head = nn.Linear(d, p * p * 2)
        self.pose_head = nn.Linear(d, 7)
        with torch.no_grad():
            for prm in self.parameters():
                prm.copy_(torch.randn(prm.shape, generator=gen) * 0.2)
            for mod in self.modules():
                if isinstance(mod, nn.LayerNorm):
                    mod.weight.fill_(1.0)
                    mod.bias.zero_()

    # ---- encoder ----------------------------------------------------------------------
    def encode(self, img: Tensor) -> Tensor:
        """[B, 3, H, W] in [−1, 1] → encoder tokens [B, N, E] (after ``enc_norm``)."""
        x = self.patch_embed(img).flatten(2).transpose(1, 2) + self.enc_pos
        for blk in self.enc_blocks:
            x = blk(x)
        return self.enc_norm(x)

    def init_stream(self, batch_size: int = 1) -> ToyStreamState:
        """Fresh stream state (frame 0)."""
        state = self.decoder_embed_state(self.register_tokens.weight)[None]
        state = state.expand(batch_size, -1, -1).contiguous()
        mem = self.mem_init.expand(batch_size, -1, -1).contiguous()
        return ToyStreamState(state, mem, state.clone(), mem.clone(), 0)

    # ---- decoder ----------------------------------------------------------------------
    def _decoder(
        self, state_feat: Tensor, current_feat: Tensor, pose_feat: Tensor
    ) -> tuple[tuple[Tensor, ...], tuple[Tensor, ...]]:
        """Dual-stream decoder. Returns (state outputs, image outputs), each of length L + 1:
        ``[S_{t−1}, S¹, …, LN_s(S^L)]`` and ``[feat, X¹, …, LN(X^L)]`` (X includes the pose
        token at index 0)."""
        x = torch.cat([pose_feat, self.decoder_embed(current_feat)], dim=1)
        s = state_feat
        states, images = [s], [current_feat]
        for blk_state, blk_img in zip(self.dec_blocks_state, self.dec_blocks):
            s_new, _ = blk_state(s, x)
            x_new, _ = blk_img(x, s)
            s, x = s_new, x_new
            states.append(s)
            images.append(x)
        states[-1] = self.dec_norm_state(states[-1])
        images[-1] = self.dec_norm(images[-1])
        return tuple(states), tuple(images)

    def _recurrent_rollout(
        self, state_feat: Tensor, current_feat: Tensor, pose_feat: Tensor
    ) -> tuple[Tensor, tuple[Tensor, ...]]:
        """Run the decoder; return the candidate state [B, S, D] and the image outputs."""
        states, images = self._decoder(state_feat, current_feat, pose_feat)
        return states[-1], images

    # ---- heads ------------------------------------------------------------------------
    def _heads(self, dec: tuple[Tensor, ...]) -> dict[str, Tensor]:
        cfg = self.config
        (h, w), p = cfg.img_size, cfg.patch
        tokens = dec[-1][:, 1:]
        b = tokens.shape[0]
        raw = self.depth_head(tokens).reshape(b, h // p, w // p, p, p, 2)
        raw = raw.permute(0, 1, 3, 2, 4, 5).reshape(b, h, w, 2)
        depth = torch.exp(raw[..., 0].clamp(-5, 5))
        conf = 1 + torch.exp(raw[..., 1].clamp(-5, 5))
        v, u = torch.meshgrid(
            torch.arange(h, dtype=depth.dtype, device=depth.device),
            torch.arange(w, dtype=depth.dtype, device=depth.device),
            indexing="ij",
        )
        rays = torch.stack(
            [(u - w / 2) / cfg.focal, (v - h / 2) / cfg.focal, torch.ones_like(u)], -1
        )
        pts_self = depth[..., None] * rays
        pose = self.pose_head(dec[-1][:, 0])
        rot = _quat_to_rot(F.normalize(pose[:, 3:], dim=-1))
        c2w = torch.eye(4, dtype=pose.dtype, device=pose.device).repeat(b, 1, 1)
        c2w[:, :3, :3] = rot
        c2w[:, :3, 3] = pose[:, :3]
        pts_world = pts_self @ rot.transpose(1, 2)[:, None] + pose[:, None, None, :3]
        return {
            "depth": depth,
            "conf": conf,
            "pts3d_self": pts_self,
            "pts3d_world": pts_world,
            "camera_pose": c2w,
        }

    # ---- one frame ----------------------------------------------------------------------
    def step(
        self,
        img: Tensor,
        stream: ToyStreamState,
        img_mask: Tensor | None = None,
        update: Tensor | None = None,
        reset: Tensor | None = None,
    ) -> tuple[dict[str, Tensor], ToyStreamState]:
        """Run one frame.

        Args:
            img: [B, 3, H, W] float in [−1, 1].
            stream: the stream state before this frame.
            img_mask, update, reset: optional BoolTensor [B] (CUT3R's per-view flags).

        Returns:
            (predictions, new stream state). Predictions: ``depth`` [B, H, W], ``conf``
            [B, H, W], ``pts3d_self`` / ``pts3d_world`` [B, H, W, 3], ``camera_pose``
            [B, 4, 4] camera-to-world.
        """
        feat = self.encode(img)
        gbar = feat.mean(dim=1, keepdim=True)
        if stream.frame == 0:
            pose_feat = self.pose_token.expand(img.shape[0], -1, -1)
        else:
            pose_feat = self.pose_query(torch.cat([gbar, stream.mem], dim=-1))
        new_state, dec = self._recurrent_rollout(stream.state_feat, feat, pose_feat)
        new_mem = self.mem_update(torch.cat([stream.mem, dec[-1][:, :1]], dim=-1))
        preds = self._heads(dec)
        b = img.shape[0]
        m = (
            torch.ones(b, dtype=torch.bool, device=img.device)
            if img_mask is None
            else img_mask.bool()
        )
        if update is not None:
            m = m & update.bool()
        mf = m.to(new_state.dtype)[:, None, None]
        state = new_state * mf + stream.state_feat * (1 - mf)
        mem = new_mem * mf + stream.mem * (1 - mf)
        frame = stream.frame + 1
        if reset is not None:
            r = reset.to(new_state.dtype)[:, None, None]
            state = stream.init_state_feat * r + state * (1 - r)
            mem = stream.init_mem * r + mem * (1 - r)
            if bool(reset.all()):
                frame = 0
        return preds, replace(stream, state_feat=state, mem=mem, frame=frame)
