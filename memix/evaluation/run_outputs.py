"""The files of ``memix run``: per-frame outputs kept in resumable segments, then assembled.

While streaming, :class:`Segment` holds the outputs of the frames since the last snapshot and is
saved as ``DIR/.work/seg_<first frame>.npz`` (one set of arrays per frame, so frames may differ in
size); :func:`assemble` turns the stored segments into
``predictions.mcap``, ``points.ply`` and ``trajectory.tum`` (each written atomically) once the
stream is done. :func:`select_points` picks a frame's points for the PLY / MCAP and
:func:`k_at_prediction` gives the intrinsics of the prediction grid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from memix.atomic import atomic_path

__all__ = ["Segment", "assemble", "k_at_prediction", "select_points"]


def select_points(
    pts: np.ndarray, conf: np.ndarray, rgb: np.ndarray, quantile: float, limit: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The points of one frame kept for the PLY / MCAP outputs.

    ``pts`` [H, W, 3] world points, ``conf`` [H, W], ``rgb`` [h, w, 3] uint8 (resized to the
    confidence grid, nearest, if it differs). Keeps the finite points whose confidence is at
    least the ``quantile`` quantile of the finite ones, then at most ``limit`` of them drawn
    with ``seed`` (in index order). Returns (points [M, 3] float32, colours [M, 3] uint8).
    """
    p = pts.reshape(-1, 3)
    c = conf.reshape(-1)
    if rgb.shape[:2] != conf.shape:
        from memix.evaluation.scoring import resize_to

        rgb = resize_to(rgb[None].astype(np.float32), conf.shape, mode="nearest")[0]
    col = np.asarray(rgb).reshape(-1, 3).astype(np.uint8)
    keep = np.isfinite(p).all(axis=1) & np.isfinite(c)
    if quantile > 0 and keep.any():
        keep &= c >= np.quantile(c[keep], quantile)
    idx = np.flatnonzero(keep)
    if idx.size > limit:
        idx = np.sort(np.random.default_rng(seed).choice(idx, size=limit, replace=False))
    return p[idx].astype(np.float32), col[idx]


FIELDS = (
    "t",
    "rgb",
    "depth",
    "conf",
    "pose",
    "gt_pose",
    "intrinsics",
    "counts",
    "mask",
    "points",
    "colors",
)


class Segment:
    """Per-frame outputs since the last snapshot (kept in memory, saved as one npz)."""

    def __init__(self, first: int) -> None:
        self.first = first
        self.items: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS}

    def add(self, **kw: np.ndarray) -> None:
        for k, v in kw.items():
            self.items[k].append(v)

    def __len__(self) -> int:
        return len(self.items["t"])

    def save(self, path: Path) -> None:
        """Write the segment atomically as one ``.npz``: array ``<name>.<i>`` is frame ``i``'s
        ``<name>`` (frames may differ in size), ``count`` the number of frames."""
        arrays: dict[str, np.ndarray] = {"count": np.int64(len(self))}
        for k, v in self.items.items():
            for i, a in enumerate(v):
                arrays[f"{k}.{i}"] = np.asarray(a)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)


def load_segment(path: Path) -> list[dict[str, np.ndarray]]:
    """The frames of a segment written by :meth:`Segment.save`, in order. A file that is not
    such a segment is a :class:`~memix.errors.InputError` naming it."""
    import zipfile

    from memix.errors import InputError

    try:
        with np.load(path, allow_pickle=False) as z:
            n = int(z["count"])
            return [{k: z[f"{k}.{i}"] for k in FIELDS} for i in range(n)]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(
            f"{path}: not a readable run segment ({type(exc).__name__}: {exc})"
        ) from exc


def k_at_prediction(
    intr: np.ndarray | None, src: tuple[int, ...], dst: tuple[int, ...], mode: str
) -> np.ndarray:
    """K of the prediction grid ``dst`` (H, W) from the input K at ``src``; NaN if absent.

    ``mode`` is the backbone's detected preprocessing
    (:func:`memix.evaluation.scoring.detect_preprocessing`): ``"center"`` = centre-crop to the
    prediction's aspect ratio, then resize; ``"resize"`` = stretch the whole frame.
    """
    from memix.evaluation.scoring import center_crop_box

    if intr is None:
        return np.full((3, 3), np.nan)
    y0, x0, h, w = center_crop_box(src, dst) if mode == "center" else (0, 0, *src[:2])
    k = np.asarray(intr, np.float64).copy()
    sy, sx = dst[0] / h, dst[1] / w
    k[0, 0] *= sx
    k[1, 1] *= sy
    k[0, 2] = (k[0, 2] - x0 + 0.5) * sx - 0.5
    k[1, 2] = (k[1, 2] - y0 + 0.5) * sy - 0.5
    return k


def assemble(out: Path, segments: list[Path], max_points: int) -> None:
    """Build predictions.mcap, points.ply and trajectory.tum from ``segments`` (frame order)."""
    from memix.evaluation.ply import subsample_points, write_ply
    from memix.evaluation.prediction_mcap import PredictionWriter
    from memix.metrics.trajectory_io import write_tum

    # run.json marks a complete, consistent set of outputs: drop an older one before the first
    # output is replaced (an interruption below leaves .work, and --resume reassembles)
    (out / "run.json").unlink(missing_ok=True)
    poses, stamps, all_pts, all_cols = [], [], [], []
    with atomic_path(out / "predictions.mcap") as tmp, PredictionWriter(tmp) as writer:
        for path in segments:
            for fr in load_segment(path):
                gt, k = fr["gt_pose"], fr["intrinsics"]
                writer.add(
                    int(fr["t"]),
                    rgb=fr["rgb"],
                    depth=fr["depth"],
                    conf=fr["conf"],
                    pose=fr["pose"],
                    points=fr["points"],
                    colors=fr["colors"],
                    write_counts=fr["counts"],
                    write_mask=fr["mask"] if fr["mask"].shape[-1] else None,
                    intrinsics=None if np.isnan(k).any() else k,
                    gt_pose=None if np.isnan(gt).any() else gt,
                )
                poses.append(fr["pose"])
                stamps.append(fr["t"])
                all_pts.append(fr["points"])
                all_cols.append(fr["colors"])
    pts = np.concatenate(all_pts)
    cols = np.concatenate(all_cols).astype(np.uint8)
    idx = subsample_points(pts.shape[0], max_points, seed=0)
    write_ply(out / "points.ply", pts[idx], cols[idx])
    ts = np.asarray(stamps).astype(np.float64) / 1e9
    write_tum(out / "trajectory.tum", np.stack(poses), ts)
