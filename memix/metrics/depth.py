"""Video-depth metrics (CUT3R / TTT3R / MeMix ``eval/video_depth`` protocol).

Conventions
-----------
* Depth maps are ``[T, H, W]`` (or ``[H, W]``) float arrays of z-depth in metres; prediction and
  ground truth have the same shape (resize predictions to the GT size before calling).
* **Valid pixels**: ``gt > 0`` and, if ``max_depth`` is given, ``gt < max_depth``. All frames of a
  sequence are flattened together, so alignment is **per sequence**.
* **Alignment modes** (fit on the valid pixels only):

  - ``"metric"``: none.
  - ``"median"``: ``s = median(gt) / median(pred)``.
  - ``"scale"``: the official L1 scale: ``s₀ = mean(gt) / mean(pred)``, then 10 IRLS iterations
    ``w = 1 / (|s·pred − gt| + 1e-8)``, ``s = Σ w·pred·gt / Σ w·pred²``; ``s`` clamped to ≥ 1e-3.
  - ``"scale&shift"``: the official L1 scale-and-shift: Adam (lr 1e-4, β = (0.9, 0.999),
    ε = 1e-8) on ``Σ |s·pred + t − gt|`` for at most 1000 steps, stopping when the loss changes
    by < 1e-6; initialised at ``s = median(gt)/median(pred)``, ``t = 0``. (Implemented in numpy
    float64, step for step as ``torch.optim.Adam``.)

* ``post_clip_max`` (Sintel: 70) clips the aligned prediction from above before the metrics.
* **Metrics** (:class:`DepthMetrics`): Abs Rel = mean(|p − g| / g); Sq Rel = mean((p − g)² / g);
  RMSE; log RMSE (p clamped to ≥ 1e-5 first); δ<1.25ᵏ = mean(max(p/g, g/p) < 1.25ᵏ), k = 1, 2, 3.
* Across sequences, :func:`aggregate` averages each metric **weighted by valid pixels**.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

__all__ = [
    "ALIGN_MODES",
    "AlignMode",
    "DepthMetrics",
    "aggregate",
    "align_depth",
    "depth_metrics",
    "evaluate_depth",
    "fit_l1_scale",
    "fit_l1_scale_shift",
]

AlignMode = Literal["metric", "median", "scale", "scale&shift"]
ALIGN_MODES: tuple[str, ...] = ("metric", "median", "scale", "scale&shift")


@dataclass(frozen=True)
class DepthMetrics:
    """Depth errors of one sequence (or an aggregate); ``scale``/``shift`` are the fitted values."""

    abs_rel: float
    sq_rel: float
    rmse: float
    log_rmse: float
    delta_1: float
    delta_2: float
    delta_3: float
    valid_pixels: int
    scale: float = 1.0
    shift: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def fit_l1_scale(pred: np.ndarray, gt: np.ndarray, iterations: int = 10) -> float:
    """The official IRLS L1 scale (see module docstring). ``pred``/``gt``: 1-D valid pixels."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    s = float(np.mean(g) / np.mean(p))
    for _ in range(iterations):
        w = 1.0 / (np.abs(s * p - g) + 1e-8)
        s = float(np.sum(w * p * g) / np.sum(w * p * p))
    return max(s, 1e-3)


def fit_l1_scale_shift(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    lr: float = 1e-4,
    max_iters: int = 1000,
    tol: float = 1e-6,
) -> tuple[float, float]:
    """The official Adam L1 scale-and-shift fit (see module docstring). Returns ``(s, t)``."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    params = np.array([float(np.median(g) / np.median(p)), 0.0])
    m = np.zeros(2)
    v = np.zeros(2)
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    prev_loss: float | None = None
    for step in range(1, max_iters + 1):
        r = params[0] * p + params[1] - g
        loss = float(np.sum(np.abs(r)))
        sign = np.sign(r)
        grad = np.array([np.sum(sign * p), np.sum(sign)])
        m = beta1 * m + (1 - beta1) * grad
        v = beta2 * v + (1 - beta2) * grad * grad
        m_hat = m / (1 - beta1**step)
        denom = np.sqrt(v) / np.sqrt(1 - beta2**step) + eps
        params = params - lr * m_hat / denom
        if prev_loss is not None and abs(prev_loss - loss) < tol:
            break
        prev_loss = loss
    return float(params[0]), float(params[1])


def _valid_mask(gt: np.ndarray, max_depth: float | None) -> np.ndarray:
    mask = gt > 0
    if max_depth is not None:
        mask &= gt < max_depth
    return mask & np.isfinite(gt)


def align_depth(
    pred: np.ndarray,
    gt: np.ndarray,
    mode: AlignMode = "scale",
    *,
    max_depth: float | None = None,
) -> tuple[float, float]:
    """Fit the per-sequence ``(scale, shift)`` of ``mode`` on the valid pixels."""
    pred_a, gt_a = _check_pair(pred, gt)
    mask = _valid_mask(gt_a, max_depth) & np.isfinite(pred_a)
    if not mask.any():
        raise ValueError("align_depth: no valid ground-truth pixels (gt > 0 and below max_depth)")
    p, g = pred_a[mask], gt_a[mask]
    return _fit(p, g, mode)


def _fit(p: np.ndarray, g: np.ndarray, mode: str) -> tuple[float, float]:
    if mode == "metric":
        return 1.0, 0.0
    if mode == "median":
        return float(np.median(g) / np.median(p)), 0.0
    if mode == "scale":
        return fit_l1_scale(p, g), 0.0
    if mode == "scale&shift":
        return fit_l1_scale_shift(p, g)
    raise ValueError(f"unknown depth alignment mode {mode!r}; valid: {', '.join(ALIGN_MODES)}")


def depth_metrics(pred: np.ndarray, gt: np.ndarray) -> DepthMetrics:
    """Errors of already aligned 1-D valid-pixel arrays (``gt > 0``)."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    diff = p - g
    abs_rel = float(np.mean(np.abs(diff) / g))
    sq_rel = float(np.mean(diff**2 / g))
    rmse = float(np.sqrt(np.mean(diff**2)))
    pc = np.maximum(p, 1e-5)
    log_rmse = float(np.sqrt(np.mean((np.log(pc) - np.log(g)) ** 2)))
    ratio = np.maximum(pc / g, g / pc)
    return DepthMetrics(
        abs_rel=abs_rel,
        sq_rel=sq_rel,
        rmse=rmse,
        log_rmse=log_rmse,
        delta_1=float(np.mean(ratio < 1.25)),
        delta_2=float(np.mean(ratio < 1.25**2)),
        delta_3=float(np.mean(ratio < 1.25**3)),
        valid_pixels=int(p.size),
    )


def evaluate_depth(
    pred: np.ndarray,
    gt: np.ndarray,
    mode: AlignMode = "scale",
    *,
    max_depth: float | None = None,
    post_clip_max: float | None = None,
) -> DepthMetrics:
    """Align one sequence's prediction to its GT with ``mode`` and compute the errors.

    Args:
        pred: [T, H, W] (or [H, W]) predicted depth, same shape as ``gt``.
        gt: ground-truth depth; pixels ≤ 0 (or ≥ ``max_depth``) are ignored.
        mode: one of :data:`ALIGN_MODES`.
        max_depth: depth cap of the valid mask (Sintel/Bonn: 70; KITTI: None).
        post_clip_max: clip the aligned prediction to at most this (Sintel: 70).
    """
    pred_a, gt_a = _check_pair(pred, gt)
    valid_gt = _valid_mask(gt_a, max_depth)
    mask = valid_gt & np.isfinite(pred_a)
    if not mask.any():
        why = (
            "no valid ground-truth pixels (gt > 0 and below max_depth)"
            if not valid_gt.any()
            else f"the prediction is NaN or inf at all {int(valid_gt.sum())} valid GT pixels"
        )
        raise ValueError(f"evaluate_depth: {why}")
    p, g = pred_a[mask], gt_a[mask]
    s, t = _fit(p, g, mode)
    aligned = s * p + t
    if post_clip_max is not None:
        aligned = np.minimum(aligned, post_clip_max)
    m = depth_metrics(aligned, g)
    return DepthMetrics(**{**m.to_dict(), "scale": s, "shift": t})


def aggregate(per_sequence: Sequence[DepthMetrics]) -> DepthMetrics:
    """Valid-pixel-weighted average over sequences (scale/shift are averaged likewise)."""
    if not per_sequence:
        raise ValueError("aggregate: no sequences")
    w = np.array([m.valid_pixels for m in per_sequence], dtype=np.float64)
    total = float(w.sum())
    fields = [f for f in DepthMetrics.__dataclass_fields__ if f != "valid_pixels"]
    vals = {
        f: float(np.sum(w * np.array([getattr(m, f) for m in per_sequence])) / total)
        for f in fields
    }
    return DepthMetrics(**vals, valid_pixels=int(total))


def _check_pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape:
        raise ValueError(
            f"depth prediction shape {p.shape} differs from ground truth {g.shape}; "
            "resize the prediction to the GT size first"
        )
    return p, g
