"""Video-depth metrics (CUT3R / TTT3R / MeMix ``eval/video_depth`` protocol).

Conventions
-----------
* Depth maps are ``[T, H, W]`` (or ``[H, W]``) float arrays of z-depth in metres; prediction and
  ground truth have the same shape (resize predictions to the GT size before calling).
* **Valid pixels** (:func:`valid_depth_mask`): ``gt`` finite, ``gt > 0`` and, if ``max_depth`` is
  given, ``gt < max_depth``. All frames of a sequence are flattened together, so alignment is
  **per sequence**. The prediction must be finite at every valid pixel: a NaN or inf there is
  refused (naming how many and where the first one is) rather than left out, which would score
  the prediction on the pixels where it did not fail.
* **Alignment modes** (fit on the valid pixels only):

  - ``"metric"``: none.
  - ``"median"``: ``s = median(gt) / median(pred)``.
  - ``"scale"``: the official L1 scale: ``s₀ = mean(gt) / mean(pred)``, then 10 IRLS iterations
    ``w = 1 / (|s·pred − gt| + 1e-8)``, ``s = Σ w·pred·gt / Σ w·pred²``; ``s`` clamped to ≥ 1e-3.
  - ``"scale&shift"``: the official L1 scale-and-shift: Adam (lr 1e-4, β = (0.9, 0.999),
    ε = 1e-8) on ``Σ |s·pred + t − gt|`` for at most 1000 steps, stopping when the loss changes
    by < 1e-6; initialised at ``s = median(gt)/median(pred)``, ``t = 0``, where the medians
    follow ``torch.median`` as the official code does: the *lower* of the two middle values for
    an even count. (Implemented in numpy float64, step for step as ``torch.optim.Adam``.)

  A fit that is undefined (the prediction's mean or median over the valid pixels is 0, e.g. an
  all-zero prediction) raises ``ValueError`` naming the mode instead of returning NaN metrics.

* ``post_clip_max`` (Sintel: 70) clips the aligned prediction from above before the metrics.
* **Metrics** (:class:`DepthMetrics`): Abs Rel = mean(|p − g| / g); Sq Rel = mean((p − g)² / g);
  RMSE; log RMSE (p clamped to ≥ 1e-5 first); δ<1.25ᵏ = mean(max(p/g, g/p) < 1.25ᵏ), k = 1, 2, 3
  (strict, with the clamped p, as the official ``depth_evaluation``).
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
    "lower_median",
    "valid_depth_mask",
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
    """The official IRLS L1 scale (see module docstring). ``pred``/``gt``: 1-D valid pixels.

    Raises:
        ValueError: the mean of ``pred`` is 0 (no scale maps it onto ``gt``) or the fit is not
            finite.
    """
    p, g = _fit_inputs(pred, gt, "fit_l1_scale")
    mean_p = float(np.mean(p))
    if mean_p == 0.0:
        raise ValueError(
            f"fit_l1_scale: the prediction's mean over the {p.size} valid pixels is 0; "
            "no scale maps it onto the ground truth"
        )
    s = float(np.mean(g) / mean_p)
    for _ in range(iterations):
        w = 1.0 / (np.abs(s * p - g) + 1e-8)
        s = float(np.sum(w * p * g) / np.sum(w * p * p))
    if not np.isfinite(s):
        raise ValueError(f"fit_l1_scale: the IRLS scale over {p.size} valid pixels is {s}")
    return max(s, 1e-3)


def fit_l1_scale_shift(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    lr: float = 1e-4,
    max_iters: int = 1000,
    tol: float = 1e-6,
) -> tuple[float, float]:
    """The official Adam L1 scale-and-shift fit (see module docstring). Returns ``(s, t)``.

    Raises:
        ValueError: the (lower) median of ``pred`` is 0, so the initial scale is undefined.
    """
    p, g = _fit_inputs(pred, gt, "fit_l1_scale_shift")
    med_p = lower_median(p)
    if med_p == 0.0:
        raise ValueError(
            f"fit_l1_scale_shift: the prediction's median over the {p.size} valid pixels is 0; "
            "the initial scale median(gt) / median(pred) is undefined"
        )
    params = np.array([lower_median(g) / med_p, 0.0])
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


def lower_median(x: np.ndarray) -> float:
    """``torch.median``'s median of a non-empty array: the lower middle value for an even count
    (``np.median`` averages the two middle values instead)."""
    flat = np.asarray(x, dtype=np.float64).ravel()
    k = (flat.size - 1) // 2
    return float(np.partition(flat, k)[k])


def _fit_inputs(pred: np.ndarray, gt: np.ndarray, who: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64).ravel()
    g = np.asarray(gt, dtype=np.float64).ravel()
    if p.size == 0 or p.shape != g.shape:
        raise ValueError(
            f"{who}: need non-empty pred and gt arrays of the same size; got {p.size} and {g.size}"
        )
    if not (np.isfinite(p).all() and np.isfinite(g).all()):
        raise ValueError(f"{who}: pred and gt must be finite (pass the valid pixels only)")
    return p, g


def valid_depth_mask(gt: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """The valid ground-truth pixels: finite, ``> 0`` and (if given) ``< max_depth``."""
    g = np.asarray(gt, dtype=np.float64)
    mask = np.isfinite(g) & (g > 0)
    if max_depth is not None:
        mask &= g < max_depth
    return mask


def _valid_pairs(
    pred: np.ndarray, gt: np.ndarray, max_depth: float | None, who: str
) -> tuple[np.ndarray, np.ndarray]:
    """1-D ``(pred, gt)`` at the valid GT pixels; refuses a non-finite prediction there."""
    pred_a, gt_a = _check_pair(pred, gt)
    valid = valid_depth_mask(gt_a, max_depth)
    n_valid = int(valid.sum())
    if n_valid == 0:
        raise ValueError(f"{who}: no valid ground-truth pixels (gt > 0 and below max_depth)")
    bad = valid & ~np.isfinite(pred_a)
    n_bad = int(bad.sum())
    if n_bad == n_valid:
        raise ValueError(f"{who}: the prediction is NaN or inf at all {n_valid} valid GT pixels")
    if n_bad:
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{who}: the prediction is NaN or inf at {n_bad} of the {n_valid} valid GT pixels "
            f"(the first at index {first}); scoring only the others would hide the failure"
        )
    return pred_a[valid], gt_a[valid]


def align_depth(
    pred: np.ndarray,
    gt: np.ndarray,
    mode: AlignMode = "scale",
    *,
    max_depth: float | None = None,
) -> tuple[float, float]:
    """Fit the per-sequence ``(scale, shift)`` of ``mode`` on the valid pixels.

    Raises:
        ValueError: shapes differ, no valid GT pixel, a non-finite prediction at a valid pixel,
            an unknown mode, or a fit that is not finite (see module docstring).
    """
    p, g = _valid_pairs(pred, gt, max_depth, "align_depth")
    return _fit(p, g, mode, "align_depth")


def _fit(p: np.ndarray, g: np.ndarray, mode: str, who: str) -> tuple[float, float]:
    if mode not in ALIGN_MODES:
        raise ValueError(f"unknown depth alignment mode {mode!r}; valid: {', '.join(ALIGN_MODES)}")
    if mode == "metric":
        return 1.0, 0.0
    try:
        if mode == "median":
            med_p = float(np.median(p))
            if med_p == 0.0:
                raise ValueError(f"the prediction's median over the {p.size} valid pixels is 0")
            return float(np.median(g)) / med_p, 0.0
        if mode == "scale":
            return fit_l1_scale(p, g), 0.0
        return fit_l1_scale_shift(p, g)
    except ValueError as exc:
        raise ValueError(f"{who}: no {mode!r} alignment: {exc}") from None


def depth_metrics(pred: np.ndarray, gt: np.ndarray) -> DepthMetrics:
    """Errors of already aligned valid-pixel arrays (same size, finite, ``gt > 0``).

    Raises:
        ValueError: empty or differently sized inputs, a non-finite value, or ``gt ≤ 0``.
    """
    p, g = _fit_inputs(pred, gt, "depth_metrics")
    if not (g > 0).all():
        raise ValueError(
            f"depth_metrics: gt must be > 0 at every pixel; {int((g <= 0).sum())} are not "
            "(select the valid pixels first)"
        )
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
        pred: [T, H, W] (or [H, W]) predicted depth, same shape as ``gt``, finite wherever
            ``gt`` is valid.
        gt: ground-truth depth; pixels ≤ 0, NaN, inf (or ≥ ``max_depth``) are ignored.
        mode: one of :data:`ALIGN_MODES`.
        max_depth: depth cap of the valid mask (Sintel/Bonn: 70; KITTI: None).
        post_clip_max: clip the aligned prediction to at most this (Sintel: 70).

    Raises:
        ValueError: as :func:`align_depth`.
    """
    p, g = _valid_pairs(pred, gt, max_depth, "evaluate_depth")
    s, t = _fit(p, g, mode, "evaluate_depth")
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
    if total <= 0:
        raise ValueError("aggregate: the sequences have no valid pixels in total")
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
