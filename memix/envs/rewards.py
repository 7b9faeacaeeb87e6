"""Per-frame errors used as rewards by ``memix/Reconstruction-v0``.

Abs Rel is :mod:`memix.metrics.depth`'s (median alignment, then ``depth_metrics``); this module
only adds what a single-frame reward needs around it: resizing the ground truth to the
prediction and the valid-pixel rule for a prediction that may be non-finite.
"""

from __future__ import annotations

import numpy as np

from memix.metrics.depth import align_depth, depth_metrics, valid_depth_mask


def resize_nearest(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour resize of [H, W] ``a`` to [h, w] (pixel-centre sampling)."""
    ys = np.minimum(((np.arange(h) + 0.5) * a.shape[0] / h).astype(np.int64), a.shape[0] - 1)
    xs = np.minimum(((np.arange(w) + 0.5) * a.shape[1] / w).astype(np.int64), a.shape[1] - 1)
    return a[ys[:, None], xs[None, :]]


def abs_rel_median(pred: np.ndarray, gt: np.ndarray) -> float | None:
    """Abs Rel ``mean(|s·pred − gt| / gt)`` with ``s = median(gt) / median(pred)`` over pixels
    where gt is finite and > 0 and pred is finite and > 0. ``gt`` is resized to ``pred``'s shape.
    None if no pixel is valid.
    """
    p = np.asarray(pred, dtype=np.float64)
    g = resize_nearest(np.asarray(gt, dtype=np.float64), *p.shape)
    valid = valid_depth_mask(g) & np.isfinite(p) & (p > 0)
    if not valid.any():
        return None
    pv, gv = p[valid], g[valid]
    scale, _ = align_depth(pv, gv, "median")
    return depth_metrics(scale * pv, gv).abs_rel


def pose_errors(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(rotation angle error, translation direction angle error) in radians between two
    [4, 4] camera-to-world poses; the direction error is 0 when either translation is ~0."""
    r = pred[:3, :3].T @ gt[:3, :3]
    rot = float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))
    a, b = pred[:3, 3], gt[:3, 3]
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-9 or nb < 1e-9:
        return rot, 0.0
    return rot, float(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0)))
