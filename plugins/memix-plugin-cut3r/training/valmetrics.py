"""Minimal metrics for validation during training (numpy only).

* ``abs_rel``: mean |s·d̂ − d| / d with one per-sequence scale s = median(d) / median(d̂)
  over all pixels of all frames (the video-depth "per-sequence median scale" protocol).
* ``delta_125``: fraction of pixels with max(s·d̂/d, d/(s·d̂)) < 1.25, same scale.
* ``ate``: RMSE of camera centres after the least-squares Sim(3) (Umeyama) alignment of the
  predicted centres onto the ground truth.

Shapes: depths ``[T, H, W]``; centres ``[T, 3]``.
"""

from __future__ import annotations

import numpy as np


def median_scale(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.median(gt) / max(np.median(pred), 1e-12))


def rel_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """|s·d̂ − d| / d per pixel, s the sequence's median scale; shapes [T, H, W]."""
    return np.abs(median_scale(pred, gt) * pred - gt) / gt


def abs_rel(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.mean(rel_errors(pred, gt)))


def delta_125(pred: np.ndarray, gt: np.ndarray) -> float:
    s = median_scale(pred, gt)
    r = np.maximum(s * pred / gt, gt / np.maximum(s * pred, 1e-12))
    return float(np.mean(r < 1.25))


def umeyama_sim3(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares (s, R, t) with dst ≈ s·R·src + t. src, dst: [T, 3]."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    e = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2, 2] = -1
    r = u @ e @ vt
    var = (xs**2).sum() / len(src)
    s = float(np.trace(np.diag(d) @ e) / var) if var > 1e-12 else 0.0
    return s, r, mu_d - s * r @ mu_s


def ate(pred_centres: np.ndarray, gt_centres: np.ndarray) -> float:
    s, r, t = umeyama_sim3(pred_centres, gt_centres)
    aligned = (s * (r @ pred_centres.T)).T + t
    return float(np.sqrt(np.mean(np.sum((aligned - gt_centres) ** 2, axis=1))))
