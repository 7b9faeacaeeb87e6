"""DPT head ``DPTPts3dPose`` (the 512 checkpoint), with the upstream state-dict layout.

Each ``DPTOutputAdapter`` reads 4 hooked tensors (encoder output [B, N, E] and three
decoder image-stream tensors [B, N, D], pose token removed), reassembles them at strides
4, 8, 16 and 32 of the image (``act_postprocess``), projects them to 256 channels
(``scratch.layer_rn`` — the same modules also registered as ``scratch.layer{1..4}_rn``,
so both names appear in the state dict), fuses them coarse to fine (``refinenet4..1``)
and regresses a full-resolution map with ``head``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..blocks import ConditionModulationBlock
from ..rope import RoPE2D
from .linear import PoseDecoder
from .postprocess import postprocess, postprocess_pose, postprocess_rgb

_LAYER_DIMS = (96, 192, 384, 768)
_FEATURE_DIM = 256
_LAST_DIM = 128


def _conv3(cin: int, cout: int, bias: bool = True) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, stride=1, padding=1, bias=bias)


def _token_grid(tokens: torch.Tensor, nh: int, nw: int) -> torch.Tensor:
    """[B, nh·nw, C] tokens (row-major patches) as a [B, C, nh, nw] map in channels-last
    memory: a fresh copy viewed through a permute, as the official code's concatenate +
    rearrange makes it. The convolutions then keep channels-last all the way down the DPT
    (the official numerics, and oneDNN's faster path at the released size); a strided view
    of the sliced decoder tokens sends them down the NCHW path instead (up to 1e-4 apart
    and about 1.2x slower at 512x384)."""
    b, _, c = tokens.shape
    return torch.cat([tokens], dim=-1).view(b, nh, nw, c).permute(0, 3, 1, 2)


class Interpolate(nn.Module):
    """Bilinear ×``scale_factor`` resampling with ``align_corners=True``."""

    def __init__(self, scale_factor: float):
        super().__init__()
        self.scale_factor = scale_factor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, scale_factor=self.scale_factor, mode="bilinear", align_corners=True)


class ResidualConvUnit(nn.Module):
    """x + conv2(relu(conv1(relu(x))))."""

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = _conv3(features, features)
        self.conv2 = _conv3(features, features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(F.relu(self.conv1(F.relu(x)))) + x


class FeatureFusionBlock(nn.Module):
    """out = RCU2(x0 [+ RCU1(x1)]); bilinear ×2 (align_corners); 1×1 ``out_conv``."""

    def __init__(self, features: int):
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, kernel_size=1)
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x0: torch.Tensor, x1: torch.Tensor | None = None) -> torch.Tensor:
        out = x0 if x1 is None else x0 + self.resConfUnit1(x1)
        out = self.resConfUnit2(out)
        out = F.interpolate(out, scale_factor=2, mode="bilinear", align_corners=True)
        return self.out_conv(out)


class DPTOutputAdapter(nn.Module):
    """One DPT decoder producing a [B, num_channels, H, W] map from 4 token tensors."""

    def __init__(self, num_channels: int, dim_tokens: tuple[int, int, int, int], patch_size: int):
        super().__init__()
        self.patch_size = patch_size
        ld, fd = _LAYER_DIMS, _FEATURE_DIM
        scratch = nn.Module()
        # registration order matches upstream: layer1_rn..layer4_rn, then the alias list
        for i in range(4):
            setattr(scratch, f"layer{i + 1}_rn", _conv3(ld[i], fd, bias=False))
        scratch.layer_rn = nn.ModuleList([getattr(scratch, f"layer{i + 1}_rn") for i in range(4)])
        for i in range(4):
            setattr(scratch, f"refinenet{i + 1}", FeatureFusionBlock(fd))
        self.scratch = scratch
        self.head = nn.Sequential(
            _conv3(fd, fd // 2),
            Interpolate(2),
            _conv3(fd // 2, _LAST_DIM),
            nn.ReLU(inplace=True),  # in place as upstream: one full-resolution map less
            nn.Conv2d(_LAST_DIM, num_channels, kernel_size=1),
        )
        self.act_postprocess = nn.ModuleList(
            [
                nn.Sequential(
                    nn.Conv2d(dim_tokens[0], ld[0], kernel_size=1),
                    nn.ConvTranspose2d(ld[0], ld[0], kernel_size=4, stride=4),
                ),
                nn.Sequential(
                    nn.Conv2d(dim_tokens[1], ld[1], kernel_size=1),
                    nn.ConvTranspose2d(ld[1], ld[1], kernel_size=2, stride=2),
                ),
                nn.Sequential(nn.Conv2d(dim_tokens[2], ld[2], kernel_size=1)),
                nn.Sequential(
                    nn.Conv2d(dim_tokens[3], ld[3], kernel_size=1),
                    nn.Conv2d(ld[3], ld[3], kernel_size=3, stride=2, padding=1),
                ),
            ]
        )

    def forward(self, tokens: list[torch.Tensor], image_size: tuple[int, int]) -> torch.Tensor:
        H, W = image_size
        nh, nw = H // self.patch_size, W // self.patch_size
        layers = [_token_grid(t, nh, nw) for t in tokens]
        layers = [self.act_postprocess[i](x) for i, x in enumerate(layers)]
        layers = [self.scratch.layer_rn[i](x) for i, x in enumerate(layers)]
        s = self.scratch
        path4 = s.refinenet4(layers[3])[:, :, : layers[2].shape[2], : layers[2].shape[3]]
        path3 = s.refinenet3(path4, layers[2])
        path2 = s.refinenet2(path3, layers[1])
        path1 = s.refinenet1(path2, layers[0])
        return self.head(path1)


class DPTPts3dPose(nn.Module):
    """Self / cross point maps (DPT), rgb (DPT) and pose (MLP on the pose token)."""

    def __init__(
        self,
        enc_embed_dim: int,
        dec_embed_dim: int,
        dec_num_heads: int,
        patch_size: int,
        rope: RoPE2D,
        depth_mode: tuple,
        conf_mode: tuple,
        pose_mode: tuple,
        has_rgb: bool = True,
    ):
        super().__init__()
        dims = (enc_embed_dim, dec_embed_dim, dec_embed_dim, dec_embed_dim)
        self.depth_mode, self.conf_mode, self.pose_mode = depth_mode, conf_mode, pose_mode
        self.has_rgb = has_rgb
        self.dpt_self = DPTOutputAdapter(4, dims, patch_size)
        self.final_transform = nn.ModuleList(
            [ConditionModulationBlock(dec_embed_dim, dec_num_heads, rope) for _ in range(2)]
        )
        self.dpt_cross = DPTOutputAdapter(4, dims, patch_size)
        if has_rgb:
            self.dpt_rgb = DPTOutputAdapter(3, dims, patch_size)
        self.pose_head = PoseDecoder(dec_embed_dim)

    def forward(
        self, decout: list[torch.Tensor], img_shape: tuple[int, int], pos: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """``decout`` = [enc [B,N,E], dec_a [B,N,D], dec_b [B,N,D], dec_last [B,1+N,D]]."""
        pose_token, token = decout[-1][:, 0], decout[-1][:, 1:]
        pose = self.pose_head(pose_token)
        token_cross = token
        for blk in self.final_transform:
            token_cross = blk(token_cross, pose_token, pos)
        x_self = [*decout[:-1], token]
        x_cross = [*decout[:-1], token_cross]
        out: dict[str, torch.Tensor] = {}
        pts, conf = postprocess(self.dpt_self(x_self, img_shape), self.depth_mode, self.conf_mode)
        out["pts3d_in_self_view"], out["conf_self"] = pts, conf
        if self.has_rgb:
            out["rgb"] = postprocess_rgb(self.dpt_rgb(x_self, img_shape))
        out["camera_pose"] = postprocess_pose(pose, self.pose_mode)
        pts, conf = postprocess(self.dpt_cross(x_cross, img_shape), self.depth_mode, self.conf_mode)
        out["pts3d_in_other_view"], out["conf"] = pts, conf
        return out
