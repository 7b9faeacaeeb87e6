"""Linear head ``LinearPts3dPose`` (the 224 checkpoint).

Input ``decout``: the 4 hooked decoder tensors; only the last, ``dec_norm``-ed image
stream [B, 1+N, D] with the pose token first, is used. Each patch token is projected to
(3+1)·p² values and pixel-shuffled to a [B, 4, H, W] map.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..blocks import ConditionModulationBlock, Mlp
from ..rope import RoPE2D
from .postprocess import postprocess, postprocess_pose, postprocess_rgb


class PoseDecoder(nn.Module):
    """Mlp(D → 4D → 7): the raw pose vector from the pose token [B, D]."""

    def __init__(self, hidden_size: int, mlp_ratio: int = 4):
        super().__init__()
        self.mlp = Mlp(hidden_size, hidden_size * mlp_ratio, 7)

    def forward(self, pose_feat: torch.Tensor) -> torch.Tensor:
        return self.mlp(pose_feat)


class LinearPts3dPose(nn.Module):
    """Self / cross point maps, rgb and pose from per-patch MLPs (upstream state-dict names)."""

    def __init__(
        self,
        dec_embed_dim: int,
        dec_num_heads: int,
        patch_size: int,
        rope: RoPE2D,
        depth_mode: tuple,
        conf_mode: tuple,
        pose_mode: tuple,
        has_rgb: bool = True,
        mlp_ratio: float = 4.0,
    ):
        super().__init__()
        D, p = dec_embed_dim, patch_size
        hidden = int(mlp_ratio * D)
        self.patch_size = p
        self.depth_mode, self.conf_mode, self.pose_mode = depth_mode, conf_mode, pose_mode
        self.has_rgb = has_rgb
        self.proj = Mlp(D, hidden, 4 * p * p)
        if has_rgb:
            self.rgb_proj = Mlp(D, hidden, 3 * p * p)
        self.pose_head = PoseDecoder(D)
        self.final_transform = nn.ModuleList(
            [ConditionModulationBlock(D, dec_num_heads, rope) for _ in range(2)]
        )
        self.cross_proj = Mlp(D, hidden, 4 * p * p)

    def _to_map(self, feat: torch.Tensor, H: int, W: int) -> torch.Tensor:
        B = feat.shape[0]
        p = self.patch_size
        feat = feat.transpose(-1, -2).reshape(B, -1, H // p, W // p)
        return F.pixel_shuffle(feat, p)

    def forward(
        self, decout: list[torch.Tensor], img_shape: tuple[int, int], pos: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Returns pts3d_in_self_view, conf_self, rgb, camera_pose (7-vector),
        pts3d_in_other_view and conf."""
        H, W = img_shape
        tokens = decout[-1]
        pose_token, tokens = tokens[:, 0], tokens[:, 1:]
        pose = self.pose_head(pose_token)
        cross = tokens
        for blk in self.final_transform:
            cross = blk(cross, pose_token, pos)
        out: dict[str, torch.Tensor] = {}
        pts, conf = postprocess(
            self._to_map(self.proj(tokens), H, W), self.depth_mode, self.conf_mode, pos_z=True
        )
        out["pts3d_in_self_view"], out["conf_self"] = pts, conf
        if self.has_rgb:
            out["rgb"] = postprocess_rgb(self._to_map(self.rgb_proj(tokens), H, W))
        out["camera_pose"] = postprocess_pose(pose, self.pose_mode)
        pts, conf = postprocess(
            self._to_map(self.cross_proj(cross), H, W), self.depth_mode, self.conf_mode
        )
        out["pts3d_in_other_view"], out["conf"] = pts, conf
        return out
