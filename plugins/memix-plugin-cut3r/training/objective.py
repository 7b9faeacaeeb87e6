"""CUT3R's training objective, written from its description (DUSt3R / CUT3R losses).

Per sequence of T frames (B sequences in a batch):

* ground truth: ``X_self[t]`` = back-projected depth in camera t (OpenCV axes),
  ``X_world[t]`` = the same points in camera 0's frame (``inv(c2w_0) · c2w_t``), and the
  relative poses ``P_t = inv(c2w_0) · c2w_t`` as (t, q) with q = (w, x, y, z), w ≥ 0;
* scale normalisation (``avg_dis``), chosen by ``norm`` (:data:`NORM_MODES`). The same
  factor divides that side's self-view points, world points and pose translations.

  - ``"world-mean"`` (the default; every shipped run): the GT is divided by z_gt = the mean
    distance to the origin of all GT world points of the sequence, the prediction by z_pr,
    the same mean over its predicted world (cross-view) points.
  - ``"cut3r"``: CUT3R's ``Regr3DPose`` with ``norm_mode='avg_dis'`` on a non-metric
    dataset. Each factor is a weighted mean distance over the self-view *and* world points
    together, the weights being the head's detached log-confidence clipped at 1e-3 (self
    confidence for self points, cross confidence for world points, on both sides); both
    factors are clipped at 1e-3.
  - ``"cut3r-metric"``: CUT3R's ``'?avg_dis'`` on a metric dataset (as its configs train
    every metric set, synthetic renders included): z_gt as for ``"cut3r"``, and the
    prediction divided by the same z_gt, so it is supervised in metres;
* confidence-weighted regression (``ConfLoss(L21)``) for both point maps:
  ``mean(‖x̂ − x‖ · c − α · log c)`` with c ≥ 1 the head's confidence, α = 0.2;
* pose loss: ``mean_t ‖t̂_t − t_t‖ + ‖q̂_t − q_t‖`` after the same normalisation;
  optionally (not in CUT3R) a scale-free term on the direction of each frame-to-frame
  step (``step_motion.py``).

Shapes: points ``[B, T, H, W, 3]``, confidences ``[B, T, H, W]``, poses ``[B, T, 7]``
``(tx, ty, tz, qw, qx, qy, qz)``, c2w ``[B, T, 4, 4]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from step_motion import step_direction_loss


def reg_dense_depth(xyz: torch.Tensor, pos_z: bool) -> torch.Tensor:
    """§1.6 'exp' depth mode: optional sign(z) flip, then radius r → expm1(r). xyz [..., 3]."""
    if pos_z:
        xyz = xyz * torch.sign(xyz[..., 2:3])
    d = xyz.norm(dim=-1, keepdim=True)
    return xyz / d.clamp_min(1e-8) * torch.expm1(d)


def postprocess_map(raw: torch.Tensor, pos_z: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """raw [B, 4, H, W] → (pts [B, H, W, 3], conf [B, H, W] = 1 + exp)."""
    f = raw.permute(0, 2, 3, 1)
    return reg_dense_depth(f[..., :3], pos_z), 1 + f[..., 3].exp()


def postprocess_pose(raw: torch.Tensor) -> torch.Tensor:
    """raw [..., 7] → [..., 7] (t with expm1 radius, unit q with w ≥ 0)."""
    t, q = raw[..., :3], raw[..., 3:]
    d = t.norm(dim=-1, keepdim=True)
    t = t * torch.expm1(d) / d.clamp_min(1e-8)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    q = torch.where(q[..., :1] < 0, -q, q)
    return torch.cat([t, q], -1)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) [..., 4] → rotation [..., 3, 3] (two_s = 2/‖q‖² form)."""
    w, x, y, z = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    m = [
        1 - s * (y * y + z * z),
        s * (x * y - z * w),
        s * (x * z + y * w),
        s * (x * y + z * w),
        1 - s * (x * x + z * z),
        s * (y * z - x * w),
        s * (x * z - y * w),
        s * (y * z + x * w),
        1 - s * (x * x + y * y),
    ]
    return torch.stack(m, -1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(r: torch.Tensor) -> torch.Tensor:
    """Rotation [..., 3, 3] → unit (w, x, y, z) with w ≥ 0 (branch-free, numerically stable)."""
    m = r
    t = torch.stack(
        [
            1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        -1,
    )
    cands = torch.stack(
        [
            torch.stack(
                [
                    t[..., 0],
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    t[..., 1],
                    m[..., 1, 0] + m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] + m[..., 0, 1],
                    t[..., 2],
                    m[..., 2, 1] + m[..., 1, 2],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] + m[..., 1, 2],
                    t[..., 3],
                ],
                -1,
            ),
        ],
        -2,
    )
    best = t.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def pose7_to_c2w(p: torch.Tensor) -> torch.Tensor:
    """[..., 7] → camera-to-world [..., 4, 4] (same dtype)."""
    out = torch.zeros(*p.shape[:-1], 4, 4, dtype=p.dtype, device=p.device)
    out[..., :3, :3] = quat_to_matrix(p[..., 3:])
    out[..., :3, 3] = p[..., :3]
    out[..., 3, 3] = 1
    return out


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """depth [..., H, W], K [3, 3] → camera points [..., H, W, 3] (pixel centres at +0.5)."""
    h, w = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(h, dtype=depth.dtype, device=depth.device) + 0.5,
        torch.arange(w, dtype=depth.dtype, device=depth.device) + 0.5,
        indexing="ij",
    )
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    return torch.stack([x, y, depth], -1)


@dataclass
class Targets:
    """Ground truth for one batch (shapes in the module docstring)."""

    pts_self: torch.Tensor
    pts_world: torch.Tensor
    rel_pose: torch.Tensor  # [B, T, 7]


def make_targets(depth: torch.Tensor, c2w: torch.Tensor, K: torch.Tensor) -> Targets:
    """depth [B,T,H,W] float32, c2w [B,T,4,4] float64, K [3,3] → :class:`Targets` (float32)."""
    pts_self = backproject(depth, K.to(depth.dtype))
    rel = torch.linalg.inv(c2w[:, :1]) @ c2w  # [B,T,4,4] float64
    r = rel[..., :3, :3].to(depth.dtype)
    t = rel[..., :3, 3].to(depth.dtype)
    pts_world = torch.einsum("btij,bthwj->bthwi", r, pts_self) + t[:, :, None, None]
    pose = torch.cat([t, matrix_to_quat(rel[..., :3, :3]).to(depth.dtype)], -1)
    return Targets(pts_self, pts_world, pose)


@dataclass
class LossTerms:
    total: torch.Tensor
    self_pts: torch.Tensor
    world_pts: torch.Tensor
    pose_t: torch.Tensor
    pose_q: torch.Tensor
    self_err: torch.Tensor  # mean normalised L2 error (no confidence), for logging
    world_err: torch.Tensor
    pose_dir: torch.Tensor  # step_motion.step_direction_loss, logged whatever its weight


def log_norm(x: torch.Tensor) -> torch.Tensor:
    """x [..., 3] → x / ‖x‖ · log(1 + ‖x‖) (direction kept, radius log-compressed)."""
    r = x.norm(dim=-1, keepdim=True)
    return x / r.clamp_min(1e-8) * torch.log1p(r)


NORM_MODES = ("world-mean", "cut3r", "cut3r-metric")
"""Scale normalisations of :func:`cut3r_loss` (the module docstring defines them)."""

_CUT3R_EPS = 1e-3  # CUT3R's clip for the log-confidence weights and the norm factors


def _weighted_mean_distance(
    pts_self: torch.Tensor, w_self: torch.Tensor, pts_world: torch.Tensor, w_world: torch.Tensor
) -> torch.Tensor:
    """Per-sequence Σ w·‖x‖ / Σ w over self and world points: ``[B, T, H, W, 3]`` → ``[B]``."""
    dims = (1, 2, 3)
    num = (w_self * pts_self.norm(dim=-1)).sum(dims) + (w_world * pts_world.norm(dim=-1)).sum(dims)
    den = w_self.sum(dims) + w_world.sum(dims)
    return num / (den + 1e-8)


def norm_factors(
    pred_self: torch.Tensor,
    conf_self: torch.Tensor,
    pred_world: torch.Tensor,
    conf_world: torch.Tensor,
    gt: Targets,
    norm: str = "world-mean",
) -> tuple[torch.Tensor, torch.Tensor]:
    """(z_gt, z_pr), each ``[B]``: the divisors of the GT and of the prediction (``norm``)."""
    if norm == "world-mean":
        z_gt = gt.pts_world.norm(dim=-1).mean((1, 2, 3)).clamp_min(1e-8)
        z_pr = pred_world.norm(dim=-1).mean((1, 2, 3)).clamp_min(1e-8)
        return z_gt, z_pr
    if norm not in NORM_MODES:
        raise ValueError(f"norm must be one of {', '.join(NORM_MODES)}; got {norm!r}")
    w_self = conf_self.detach().log().clamp_min(_CUT3R_EPS)
    w_world = conf_world.detach().log().clamp_min(_CUT3R_EPS)
    z_gt = _weighted_mean_distance(gt.pts_self, w_self, gt.pts_world, w_world)
    if norm == "cut3r-metric":
        z_pr = z_gt
    else:
        z_pr = _weighted_mean_distance(pred_self, w_self, pred_world, w_world)
    return z_gt.clamp_min(_CUT3R_EPS), z_pr.clamp_min(_CUT3R_EPS)


def cut3r_loss(
    pred_self: torch.Tensor,
    conf_self: torch.Tensor,
    pred_world: torch.Tensor,
    conf_world: torch.Tensor,
    pred_pose: torch.Tensor,
    gt: Targets,
    alpha: float = 0.2,
    pose_weight: float = 1.0,
    loss_in_log: bool = False,
    log_depth_weight: float = 0.0,
    norm: str = "world-mean",
    step_direction_weight: float = 0.0,
) -> LossTerms:
    """The objective of the module docstring. Returns the total and its terms (scalars).

    ``loss_in_log`` (off in CUT3R; MASt3R's ``loss_in_log`` option) compares the normalised
    point maps after mapping each point x to x / ‖x‖ · log(1 + ‖x‖), which weights near
    points more than far ones. ``log_depth_weight`` (not in CUT3R) adds that weight times
    mean |log ẑ − log z| of the normalised self-view depths, a relative-error term.
    ``norm`` picks the scale normalisation (:data:`NORM_MODES`). ``step_direction_weight``
    (not in CUT3R) adds that weight times ``step_motion.step_direction_loss``, which is
    computed and returned as ``pose_dir`` in any case (without a gradient at weight 0).
    """
    z_gt, z_pr = norm_factors(pred_self, conf_self, pred_world, conf_world, gt, norm)
    sg = z_gt[:, None, None, None, None]
    sp = z_pr[:, None, None, None, None]
    warp = log_norm if loss_in_log else (lambda x: x)
    d_self = (warp(pred_self / sp) - warp(gt.pts_self / sg)).norm(dim=-1)
    d_world = (warp(pred_world / sp) - warp(gt.pts_world / sg)).norm(dim=-1)
    l_self = (d_self * conf_self - alpha * conf_self.log()).mean()
    l_world = (d_world * conf_world - alpha * conf_world.log()).mean()
    t_err = pred_pose[..., :3] / z_pr[:, None, None] - gt.rel_pose[..., :3] / z_gt[:, None, None]
    l_t = t_err.norm(dim=-1).mean()
    l_q = (pred_pose[..., 3:] - gt.rel_pose[..., 3:]).norm(dim=-1).mean()
    total = l_self + l_world + pose_weight * (l_t + l_q)
    if log_depth_weight:
        z_hat = (pred_self[..., 2] / sp[..., 0]).clamp_min(1e-4)
        z = (gt.pts_self[..., 2] / sg[..., 0]).clamp_min(1e-4)
        total = total + log_depth_weight * (z_hat.log() - z.log()).abs().mean()
    rot_pr, rot_gt = quat_to_matrix(pred_pose[..., 3:]), quat_to_matrix(gt.rel_pose[..., 3:])
    if step_direction_weight:
        l_dir = step_direction_loss(pred_pose, rot_pr, gt.rel_pose, rot_gt, z_gt)
        total = total + step_direction_weight * l_dir
    else:
        with torch.no_grad():
            l_dir = step_direction_loss(pred_pose, rot_pr, gt.rel_pose, rot_gt, z_gt)
    return LossTerms(
        total,
        l_self,
        l_world,
        l_t,
        l_q,
        d_self.mean().detach(),
        d_world.mean().detach(),
        l_dir.detach(),
    )
