"""Score one streamed sequence against its ground truth (pose, depth, reconstruction).

Inputs are what :mod:`memix.evaluation.runner` collects while streaming:

* ``pred.poses``: [T, 4, 4] predicted camera-to-world (world = the first frame's camera).
* ``pred.depth``: [T, h, w] predicted z-depth; ``pred.pts_world``: [T, h, w, 3];
  ``pred.conf``: [T, h, w].
* ``gt.poses``: [T, 4, 4] GT camera-to-world or None; ``gt.depth``: [T, H, W] metres
  (≤ 0 or NaN invalid) or None; ``gt.intrinsics``: [T, 3, 3] pinhole K at the GT resolution.

Because the backbones are causal, the prediction for the first N frames of a stream does not depend
on later frames; one run over ``max(N)`` frames is scored on every prefix N (exactly what N
separate runs would give).

Protocols (see docs/cut3r.md): pose = ATE/RPE after Sim(3) Umeyama on the prefix (evo's
definitions); depth = one per-sequence alignment (``depth_align``, default the official L1
``scale``; a comma-separated list scores each mode, the first as ``depth``, the others as
``depth@<mode>``) over all valid pixels of the prefix, predictions resized to the GT size (bicubic).
When the prediction's aspect ratio differs from the GT's, ``gt_crop`` decides: ``"auto"``
(default) detects from the first frame whether the backbone centre-cropped or stretched the
image (:func:`detect_preprocessing`); ``"center"`` centre-crops the GT depth and intrinsics to
the prediction's field of view; ``"resize"`` compares whole frames; ``"none"`` skips.
Reconstruction = the CUT3R ``mv_recon`` median shift/scale alignment in the first GT camera's
frame over every valid pixel, then only the points of the central ``recon_crop`` × ``recon_crop``
window of the prediction's grid (default 224, the official launchers' window of their 512×384
inputs; :func:`recon_window`) are kept, and accuracy / completeness / NC are computed on at most
``recon_max_points`` randomly sampled ones per cloud (a documented speed deviation: the official
scripts use every point), with optional ICP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from memix.metrics.depth import depth_metrics, evaluate_depth, valid_depth_mask
from memix.metrics.pose import evaluate_poses
from memix.metrics.recon import evaluate_recon

__all__ = [
    "GroundTruth",
    "Prediction",
    "ScoringSettings",
    "backproject",
    "recon_window",
    "score_prefix",
]


@dataclass
class Prediction:
    """Per-frame predictions of one stream, stacked (see module docstring)."""

    poses: np.ndarray
    depth: np.ndarray
    pts_world: np.ndarray | None
    conf: np.ndarray
    preprocessing: str | None = None
    """``"center"`` / ``"resize"`` as detected by :func:`detect_preprocessing` (or None)."""


@dataclass
class GroundTruth:
    """Per-frame ground truth of one stream (fields None when the stream lacks them).

    ``missing`` maps ``"pose"`` / ``"depth"`` / ``"intrinsics"`` to the frames that lack it
    (NaN-filled in the arrays) when only some frames have it; a prefix containing such a frame
    is skipped for the metrics that need it, naming the frames.
    """

    poses: np.ndarray | None
    depth: np.ndarray | None
    intrinsics: np.ndarray | None
    missing: dict[str, tuple[int, ...]] = field(default_factory=dict)
    unusable: dict[str, str] = field(default_factory=dict)
    """Kind → why the stream's GT of that kind is not scored (e.g. depth from another camera)."""


def _gaps(gt: GroundTruth, kinds: tuple[str, ...], n: int) -> str | None:
    """Why the first ``n`` frames cannot be scored for lack of ``kinds``, or None."""
    reasons = []
    for kind in kinds:
        frames = [i for i in gt.missing.get(kind, ()) if i < n]
        if frames:
            shown = ", ".join(map(str, frames[:10])) + (", …" if len(frames) > 10 else "")
            reasons.append(
                f"no usable ground-truth {kind} for {len(frames)} of the first {n} frames "
                f"(frame {shown})"
            )
    return "; ".join(reasons) or None


@dataclass(frozen=True)
class ScoringSettings:
    """Metric options shared by every job of an eval (part of the job fingerprint)."""

    depth_align: str = "scale"
    max_depth: float | None = 70.0
    post_clip_max: float | None = None
    recon_max_points: int = 20000
    gt_crop: str = "auto"
    icp: str = "none"
    icp_threshold: float = 0.1
    recon_crop: int | None = 224
    """Side, in pixels of the prediction's grid (the backbone's input, ``pts_world.shape[1:3]``),
    of the centred square window whose points the reconstruction metrics score, after the
    alignment over the whole frame (:func:`recon_window`); a side larger than a grid side is
    clamped to that side, so inputs of at most 224×224 are scored whole. None: the whole frame.
    The default 224 is the official ``mv_recon`` window (cx ± 112, cy ± 112 of 512×384 inputs)."""

    def __post_init__(self) -> None:
        """Refuse values that would silently give empty or NaN metrics (NaN caps, no points).

        Numbers may be Python or numpy scalars (``np.int64(5000)``, ``np.float32(70)``); numpy
        ones are stored as the equal Python number so that :meth:`to_dict` stays
        JSON-serialisable.
        Booleans are refused where a number is expected."""
        from memix.errors import InputError
        from memix.metrics.depth import ALIGN_MODES

        def positive(flag: str, name: str, allow_none: bool) -> None:
            value = getattr(self, name)
            if value is None and allow_none:
                return
            number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
                value, (bool, np.bool_)
            )
            if not number or not np.isfinite(value) or value <= 0:
                raise InputError(f"{flag} must be a finite number > 0, got {value!r}")
            if isinstance(value, (np.integer, np.floating)):  # Python numbers kept as given
                object.__setattr__(self, name, value.item())  # (they are in the fingerprint)

        positive("--max-depth", "max_depth", allow_none=True)
        positive("--post-clip-max", "post_clip_max", allow_none=True)
        positive("icp_threshold", "icp_threshold", allow_none=False)
        n = self.recon_max_points
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InputError(f"--recon-max-points must be an integer ≥ 1, got {n!r}")
        object.__setattr__(self, "recon_max_points", int(n))
        c = self.recon_crop
        if c is not None:
            if isinstance(c, (bool, np.bool_)) or not isinstance(c, (int, np.integer)) or c < 1:
                raise InputError(
                    f"--recon-crop must be an integer ≥ 1 (pixels of the prediction's grid) or "
                    f"None for the whole frame (0 or none on the command line), got {c!r}"
                )
            object.__setattr__(self, "recon_crop", int(c))
        modes = [m.strip() for m in self.depth_align.split(",") if m.strip()]
        bad = [m for m in modes if m not in ALIGN_MODES]
        if not modes or bad:
            raise InputError(
                f"--depth-align {self.depth_align!r}: valid modes are {', '.join(ALIGN_MODES)} "
                "(comma-separated)"
            )
        for name, value, valid in (
            ("--gt-crop", self.gt_crop, ("auto", "center", "resize", "none")),
            ("--icp", self.icp, ("none", "numpy", "open3d")),
        ):
            if value not in valid:
                raise InputError(f"{name} {value!r}: valid values are {', '.join(valid)}")

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def resize_to(arr: np.ndarray, size: tuple[int, int], mode: str = "bicubic") -> np.ndarray:
    """Resize [T, h, w] or [T, h, w, C] float arrays to (H, W) (torch, align_corners=False)."""
    if arr.shape[1:3] == size:
        return arr
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
    chan = x.ndim == 4
    x = x.permute(0, 3, 1, 2) if chan else x[:, None]
    kw = {"align_corners": False} if mode in ("bilinear", "bicubic") else {}
    y = F.interpolate(x, size=size, mode=mode, **kw)
    y = y.permute(0, 2, 3, 1) if chan else y[:, 0]
    return y.numpy()


def backproject(depth: np.ndarray, intrinsics: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """World points [T, H, W, 3] of depth [T, H, W], K [T, 3, 3] and c2w poses [T, 4, 4]."""
    _, h, w = depth.shape
    v, u = np.meshgrid(
        np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij"
    )
    fx, fy = intrinsics[:, 0, 0], intrinsics[:, 1, 1]
    cx, cy = intrinsics[:, 0, 2], intrinsics[:, 1, 2]
    z = depth.astype(np.float64)
    x = (u[None] - cx[:, None, None]) / fx[:, None, None] * z
    y = (v[None] - cy[:, None, None]) / fy[:, None, None] * z
    cam = np.stack([x, y, z], axis=-1)
    return np.einsum("tij,thwj->thwi", poses[:, :3, :3], cam) + poses[:, None, None, :3, 3]


def _median_normalise(pts: np.ndarray) -> tuple[np.ndarray, float, float]:
    """CUT3R mv_recon normalisation: subtract median z, scale = median ‖p − per-axis median‖."""
    out = pts.copy()
    shift_z = float(np.median(out[:, 2]))
    out[:, 2] -= shift_z
    centre = np.median(out, axis=0)
    scale = float(np.median(np.linalg.norm(out - centre, axis=1)))
    return out, shift_z, scale


def recon_window(
    gt_hw: tuple[int, ...], pred_hw: tuple[int, ...], side: int | None
) -> tuple[slice, slice]:
    """Rows and columns of the GT grid whose points the reconstruction metrics score.

    The window is ``side`` × ``side`` pixels of the prediction's grid ``pred_hw`` = (h, w), at
    rows ``h // 2 - side // 2`` to that + ``side`` and likewise for columns: with 512×384 inputs
    and side 224, the official ``mv_recon`` window ``cy ± 112``, ``cx ± 112``. A side larger
    than a grid side is clamped to it (whole rows or columns; the official slicing is only used
    with 512×384 inputs). Predictions are resized to the GT grid ``gt_hw`` = (H, W) (nearest), so
    the window's edges are scaled by H / h and W / w, rounded half up. ``side=None``: whole frame.
    """
    out = []
    for big, small in zip(gt_hw[:2], pred_hw[:2]):
        big, small = int(big), int(small)
        if side is None or side >= small:
            out.append(slice(0, big))
            continue
        lo = small // 2 - side // 2
        out.append(
            slice(math.floor(lo * big / small + 0.5), math.floor((lo + side) * big / small + 0.5))
        )
    return out[0], out[1]


def _score_recon(
    pred: Prediction, gt: GroundTruth, n: int, settings: ScoringSettings
) -> dict[str, Any]:
    assert gt.depth is not None and gt.poses is not None and gt.intrinsics is not None
    assert pred.pts_world is not None
    gt_depth = gt.depth[:n]
    size = gt_depth.shape[1:3]
    valid = np.isfinite(gt_depth) & (gt_depth > 0)
    gt_world = backproject(np.where(valid, gt_depth, 0.0), gt.intrinsics[:n], gt.poses[:n])
    pred_pts = resize_to(pred.pts_world[:n], size, mode="nearest")
    first = gt.poses[0]
    first_inv = np.linalg.inv(first)
    g = gt_world[valid] @ first_inv[:3, :3].T + first_inv[:3, 3]  # GT in camera-1 coordinates
    p = pred_pts[valid].astype(np.float64)
    if g.shape[0] == 0:
        raise ValueError("recon: no valid ground-truth depth pixel (finite and > 0)")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        at = tuple(int(i) for i in np.argwhere(valid)[int(np.argmax(bad))])
        raise ValueError(
            f"recon: the predicted world points are NaN or inf at {int(bad.sum())} of the "
            f"{g.shape[0]} valid GT pixels (the first at index {at}); scoring only the "
            "others would hide the failure"
        )
    g_n, g_shift, g_scale = _median_normalise(g)
    p_n, _, p_scale = _median_normalise(p)
    p_n *= g_scale / float(np.clip(p_scale, 1e-3, 1e3))
    g_n[:, 2] += g_shift
    p_n[:, 2] += g_shift
    g_w = g_n @ first[:3, :3].T + first[:3, 3]
    p_w = p_n @ first[:3, :3].T + first[:3, 3]
    rows, cols = recon_window(size, pred.pts_world.shape[1:3], settings.recon_crop)
    window = np.zeros(size, dtype=bool)
    window[rows, cols] = True
    keep = np.broadcast_to(window, valid.shape)[valid]  # aligned over the frame, scored inside
    if not keep.any():
        raise ValueError(
            f"recon: none of the {g.shape[0]} valid ground-truth pixels lies in the central "
            f"window (recon_crop {settings.recon_crop} of the {pred.pts_world.shape[2]}x"
            f"{pred.pts_world.shape[1]} prediction: GT rows {rows.start}-{rows.stop - 1}, "
            f"columns {cols.start}-{cols.stop - 1})"
        )
    g_w, p_w = g_w[keep], p_w[keep]
    rng = np.random.default_rng(0)
    if g_w.shape[0] > settings.recon_max_points:
        idx = np.sort(rng.choice(g_w.shape[0], settings.recon_max_points, replace=False))
        g_w, p_w = g_w[idx], p_w[idx]
    m = evaluate_recon(p_w, g_w, icp=settings.icp, icp_threshold=settings.icp_threshold)  # type: ignore[arg-type]
    return m.to_dict()


def center_crop_box(gt_hw: tuple[int, ...], pred_hw: tuple[int, ...]) -> tuple[int, int, int, int]:
    """``(y0, x0, H', W')``: the centred GT window with the prediction's aspect ratio.

    Matches a backbone preprocessing of "resize, then centre-crop" (DUSt3R/CUT3R's
    ``crop=True`` and their square 224 inputs); the full image when the aspect ratios agree
    within 2 %.
    """
    gh, gw = int(gt_hw[0]), int(gt_hw[1])
    a, b = pred_hw[0] / pred_hw[1], gh / gw
    if abs(a - b) / b <= 0.02:
        return 0, 0, gh, gw
    if b > a:  # GT is taller: crop rows
        h = round(gw * a)
        return (gh - h) // 2, 0, h, gw
    w = round(gh / a)
    return 0, (gw - w) // 2, gh, w


def detect_preprocessing(image: np.ndarray, seen: np.ndarray) -> str:
    """``"center"`` if the backbone centre-cropped ``image`` to get ``seen``, else ``"resize"``.

    Compares the image the backbone reports it saw (``FramePrediction.rgb``) with the input
    resized as a whole (stretched) and centre-cropped then resized; the closer one wins.
    """
    hw = seen.shape[:2]
    y0, x0, h, w = center_crop_box(image.shape[:2], hw)
    if (h, w) == image.shape[:2]:
        return "resize"
    img = image.astype(np.float32)[None]
    ref = seen.astype(np.float32)
    stretched = resize_to(img, hw, mode="bilinear")[0]
    cropped = resize_to(img[:, y0 : y0 + h, x0 : x0 + w], hw, mode="bilinear")[0]
    e_stretch = float(np.mean(np.abs(stretched - ref)))
    e_crop = float(np.mean(np.abs(cropped - ref)))
    return "center" if e_crop < e_stretch else "resize"


def _crop_gt(gt: GroundTruth, pred_hw: tuple[int, ...], mode: str) -> GroundTruth | str:
    """GT depth/intrinsics cropped to the prediction's field of view, or why that is refused.

    ``mode``: ``"center"`` (the backbone centre-crops: crop the GT alike), ``"resize"`` (the
    backbone stretches the whole frame: compare whole frames) or ``"none"`` (refuse when the
    aspect ratios differ). ``"auto"`` must be resolved by the caller (:func:`detect_preprocessing`).
    """
    if gt.depth is None:
        return gt
    full = (0, 0, *gt.depth.shape[1:3])
    y0, x0, h, w = center_crop_box(gt.depth.shape[1:3], pred_hw)
    if (y0, x0, h, w) == full or mode == "resize":
        return gt
    if mode != "center":
        return (
            f"prediction {pred_hw[1]}x{pred_hw[0]} has another aspect ratio than the GT "
            f"{gt.depth.shape[2]}x{gt.depth.shape[1]} and gt_crop is {mode!r}; use "
            "--gt-crop center (cropping backbone) or resize (stretching backbone)"
        )
    k = None
    if gt.intrinsics is not None:
        k = gt.intrinsics.copy()
        k[:, 0, 2] -= x0
        k[:, 1, 2] -= y0
    return GroundTruth(gt.poses, gt.depth[:, y0 : y0 + h, x0 : x0 + w], k, gt.missing, gt.unusable)


def _score_depth(
    p: np.ndarray, g: np.ndarray, mode: str, settings: ScoringSettings
) -> dict[str, Any]:
    """Sequence metrics under one alignment ``mode`` plus the per-frame Abs Rel."""
    m = evaluate_depth(
        p,
        g,
        mode,  # type: ignore[arg-type]
        max_depth=settings.max_depth,
        post_clip_max=settings.post_clip_max,
    )
    per_frame = []
    for i in range(p.shape[0]):
        mask = valid_depth_mask(g[i], settings.max_depth)  # the sequence metric's mask
        if not mask.any():
            per_frame.append(float("nan"))
            continue
        pi = m.scale * p[i][mask] + m.shift
        if settings.post_clip_max is not None:
            pi = np.minimum(pi, settings.post_clip_max)
        per_frame.append(depth_metrics(pi, g[i][mask]).abs_rel)
    return {**m.to_dict(), "alignment": mode, "per_frame_abs_rel": per_frame}


def score_prefix(
    pred: Prediction, gt: GroundTruth, n: int, tasks: set[str], settings: ScoringSettings
) -> dict[str, Any]:
    """Metrics of the first ``n`` frames for each of ``tasks`` (``pose``, ``depth``, ``recon``).

    Returns a JSON-ready dict ``{task: {...} | {"skipped": reason}}``; the pose entry also holds the
    Sim(3)-aligned predicted and GT positions (for trajectory plots), the depth entry the per-frame
    Abs Rel under the sequence alignment (for error-vs-horizon plots). A task whose metric cannot
    be computed on this prefix is skipped with the reason rather than failing the job: no Sim(3)
    alignment (a static or straight-line trajectory), no valid GT depth pixel (e.g. all beyond
    ``max_depth``; for recon, none in the ``recon_crop`` window), a prediction that is NaN or inf
    at a valid pixel (for recon, anywhere in the frame: the alignment uses every valid pixel), an
    undefined depth fit.
    """
    out: dict[str, Any] = {}
    mode = settings.gt_crop if settings.gt_crop != "auto" else (pred.preprocessing or "center")
    cropped = _crop_gt(gt, pred.depth.shape[1:3], mode)
    mismatch = cropped if isinstance(cropped, str) else None
    if not isinstance(cropped, str):
        gt = cropped
    if "pose" in tasks:
        if gt.poses is None:
            out["pose"] = {"skipped": "stream has no ground-truth poses"}
        elif gap := _gaps(gt, ("pose",), n):
            out["pose"] = {"skipped": gap}
        else:
            from memix.metrics.alignment import AlignmentError, align_trajectory

            try:
                m = evaluate_poses(pred.poses[:n], gt.poses[:n])
                aligned, _ = align_trajectory(pred.poses[:n], gt.poses[:n])
            except AlignmentError as exc:  # e.g. a static or straight-line GT trajectory
                out["pose"] = {"skipped": f"no Sim(3) alignment on the first {n} frames: {exc}"}
            else:
                out["pose"] = {
                    **m.to_dict(),
                    "positions_pred": aligned[:, :3, 3].round(6).tolist(),
                    "positions_gt": gt.poses[:n, :3, 3].round(6).tolist(),
                }
    if "depth" in tasks:
        modes = [m.strip() for m in settings.depth_align.split(",") if m.strip()]
        keys = ["depth"] + [f"depth@{m}" for m in modes[1:]]
        if gt.depth is None:
            for key in keys:
                out[key] = {"skipped": gt.unusable.get("depth", "stream has no ground-truth depth")}
        elif mismatch:
            for key in keys:
                out[key] = {"skipped": mismatch}
        elif gap := _gaps(gt, ("depth",), n):
            for key in keys:
                out[key] = {"skipped": gap}
        else:
            g = gt.depth[:n].astype(np.float64)  # NaN / inf pixels are invalid (not capped)
            p = resize_to(pred.depth[:n], g.shape[1:3]).astype(np.float64)
            for key, mode in zip(keys, modes):
                try:
                    out[key] = _score_depth(p, g, mode, settings)
                except ValueError as exc:  # no valid GT pixel, a NaN prediction, no fit
                    out[key] = {"skipped": f"first {n} frames: {exc}"}
    if "recon" in tasks:
        if "depth" in gt.unusable:
            out["recon"] = {"skipped": gt.unusable["depth"]}
        elif gt.depth is None or gt.poses is None or gt.intrinsics is None:
            out["recon"] = {"skipped": "stream lacks GT depth, poses or intrinsics"}
        elif mismatch:
            out["recon"] = {"skipped": mismatch}
        elif gap := _gaps(gt, ("depth", "pose", "intrinsics"), n):
            out["recon"] = {"skipped": gap}
        elif pred.pts_world is None:
            out["recon"] = {"skipped": "backbone gave no world point maps"}
        else:
            try:
                out["recon"] = _score_recon(pred, gt, n, settings)
            except ValueError as exc:  # no valid GT pixel (in the window), a NaN prediction, …
                out["recon"] = {"skipped": f"first {n} frames: {exc}"}
    return out
