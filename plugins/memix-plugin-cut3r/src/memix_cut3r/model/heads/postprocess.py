"""Post-processing of raw head maps into points, confidences, colours and poses.

Conventions: point maps [B, H, W, 3]; conf [B, H, W] (``1 + exp`` in 'exp' mode, ≥ 1);
rgb [B, H, W, 3] in (−1, 1); pose encoding [B, 7] = (tx, ty, tz, qw, qx, qy, qz), the
camera-to-world translation and a unit quaternion with real part first and qw ≥ 0.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def reg_dense_depth(xyz: torch.Tensor, mode: tuple, pos_z: bool = False) -> torch.Tensor:
    """Map raw xyz to points: 'exp' → xyz/‖xyz‖·expm1(‖xyz‖) (after a sign flip to z ≥ 0
    if ``pos_z``); 'square' → xyz·‖xyz‖; 'linear' → xyz."""
    kind, vmin, vmax = mode
    if not (vmin == -math.inf and vmax == math.inf):
        raise ValueError(f"depth_mode bounds must be (-inf, inf), got {mode}")
    if kind == "linear":
        return xyz
    if pos_z:
        xyz = xyz * torch.sign(xyz[..., -1:])
    d = xyz.norm(dim=-1, keepdim=True)
    xyz = xyz / d.clip(min=1e-8)
    if kind == "square":
        return xyz * d.square()
    if kind == "exp":
        return xyz * torch.expm1(d)
    raise ValueError(f"bad depth mode {kind!r}")


def reg_dense_conf(x: torch.Tensor, mode: tuple) -> torch.Tensor:
    """'exp': vmin + exp(x) (clipped at vmax − vmin); 'sigmoid': (vmax − vmin)·σ(x) + vmin."""
    kind, vmin, vmax = mode
    if kind == "exp":
        return vmin + x.exp().clip(max=vmax - vmin)
    if kind == "sigmoid":
        return (vmax - vmin) * torch.sigmoid(x) + vmin
    raise ValueError(f"bad conf mode {kind!r}")


def postprocess(
    out: torch.Tensor, depth_mode: tuple, conf_mode: tuple, pos_z: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """[B, 4, H, W] head map → (pts3d [B, H, W, 3], conf [B, H, W])."""
    fmap = out.permute(0, 2, 3, 1)
    pts = reg_dense_depth(fmap[..., 0:3], depth_mode, pos_z=pos_z)
    conf = reg_dense_conf(fmap[..., 3], conf_mode)
    return pts, conf


def postprocess_rgb(out: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """[B, 3, H, W] → rgb [B, H, W, 3] in (−1, 1)."""
    fmap = out.permute(0, 2, 3, 1)
    res = torch.sigmoid(fmap) * (1 - 2 * eps) + eps
    return (res - 0.5) * 2


def postprocess_pose(out: torch.Tensor, mode: tuple) -> torch.Tensor:
    """Raw [B, 7] → pose encoding [B, 7]: translation scaled by expm1(d)/d ('exp'),
    quaternion normalised with its real part made non-negative."""
    kind, vmin, vmax = mode
    if not (vmin == -math.inf and vmax == math.inf):
        raise ValueError(f"pose_mode bounds must be (-inf, inf), got {mode}")
    trans, quats = out[..., 0:3], out[..., 3:7]
    if kind == "linear":
        return trans
    d = trans.norm(dim=-1, keepdim=True)
    if kind == "square":
        scale = d.square() / d.clip(min=1e-8)
    elif kind == "exp":
        scale = torch.expm1(d) / d.clip(min=1e-8)
    else:
        raise ValueError(f"bad pose mode {kind!r}")
    quats = F.normalize(quats, p=2, dim=-1)
    quats = torch.where(quats[..., 0:1] < 0, -quats, quats)
    return torch.cat([trans * scale, quats], dim=-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Real-first quaternions [..., 4] → rotation matrices [..., 3, 3] (2/‖q‖² form)."""
    r, i, j, k = torch.unbind(q, -1)
    two_s = 2.0 / (q * q).sum(-1)
    o = torch.stack(
        (
            1 - two_s * (j * j + k * k),
            two_s * (i * j - k * r),
            two_s * (i * k + j * r),
            two_s * (i * j + k * r),
            1 - two_s * (i * i + k * k),
            two_s * (j * k - i * r),
            two_s * (i * k - j * r),
            two_s * (j * k + i * r),
            1 - two_s * (i * i + j * j),
        ),
        -1,
    )
    return o.reshape((*q.shape[:-1], 3, 3))


def pose_encoding_to_camera(enc: torch.Tensor) -> torch.Tensor:
    """Pose encoding [B, 7] → camera-to-world matrices [B, 4, 4] (OpenCV camera axes)."""
    c2w = torch.eye(4, dtype=enc.dtype, device=enc.device).repeat(enc.shape[0], 1, 1)
    c2w[:, :3, :3] = quaternion_to_matrix(enc[:, 3:7])
    c2w[:, :3, 3] = enc[:, :3]
    return c2w
