"""TUM RGB-D (and Bonn, same layout): ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``.

Each stream keeps its own timestamps (exact ns from the decimal seconds); the reader associates
depth (one-to-one, 20 ms) and ground truth (nearest, 20 ms) to each RGB frame, as
``associate.py`` does. Depth PNGs are 16-bit, 5000 = 1 m, 0 = missing. Ground truth is
``tx ty tz qx qy qz qw`` of the colour camera in the world: camera-to-world, stored exactly.
"""

from __future__ import annotations

import heapq
import os
from pathlib import Path

import numpy as np

from memix_stream.association import associate_one_to_one, nearest_candidates
from memix_stream.convert.calibration import FitChecker, describe
from memix_stream.convert.common import (
    ConvertError,
    image_bytes,
    image_size,
    parse_intrinsics,
    read_depth_png,
    read_list,
    require_dir,
    seconds_to_ns,
)
from memix_stream.convert.report import ConvertLog
from memix_stream.recorder import Recorder

TUM_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
    "rgbd_bonn": (542.822841, 542.576870, 315.593520, 237.756098),  # Bonn RGB-D Dynamic
}
TUM_DISTORTION = {  # plumb_bob: k1 k2 p1 p2 k3
    "freiburg1": (0.262383, -0.953104, -0.005358, 0.002628, 1.163314),
    "freiburg2": (0.231222, -0.784899, -0.003257, -0.000105, 0.917205),
    "rgbd_bonn": (0.039903, -0.099343, -0.000730, -0.000144, 0.0),
}
"""The published distortion of each camera (fr3's is zero: its images are undistorted)."""
DEPTH_SCALE = 5000.0
ASSOCIATION_NS = 20_000_000
"""The reader's default association tolerance (20 ms, TUM's ``associate.py``)."""


def _timed(rows: list[list[str]], path: os.PathLike, width: int) -> list[tuple[int, list[str]]]:
    out = []
    for i, r in enumerate(rows):
        if len(r) < width:
            raise ConvertError(f"{path}: line {i + 1} has {len(r)} fields, expected {width}")
        try:
            out.append((seconds_to_ns(r[0]), r[1:]))
        except ValueError as exc:
            raise ConvertError(f"{path}: line {i + 1}: {exc}") from None
    return out


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    log: ConvertLog,
    intrinsics: str | None = None,
    **_: object,
) -> None:
    """Convert one TUM sequence directory (``rgb.txt``, ``depth.txt``, ``groundtruth.txt``)."""
    root = require_dir(src)
    rgb = _timed(read_list(root / "rgb.txt"), root / "rgb.txt", 2)
    if not rgb:
        raise ConvertError(f"{root / 'rgb.txt'}: lists no images")
    depth, gt = [], []
    if (root / "depth.txt").is_file():
        depth = _timed(read_list(root / "depth.txt"), root / "depth.txt", 2)
    else:
        log.warn(f"{root / 'depth.txt'}: not found, the stream has no depth")
    gt_path = root / "groundtruth.txt"
    if gt_path.is_file():
        gt = _timed(read_list(gt_path), gt_path, 8)
    else:
        log.warn(f"{gt_path}: not found, the stream has no poses")
    name = root.name  # resolved: "." is the folder's own name, which names the camera
    k = parse_intrinsics(intrinsics)
    dist: tuple[float, ...] | None = None
    k_from = "--intrinsics"
    if k is None:
        for key, (fx, fy, cx, cy) in TUM_INTRINSICS.items():
            if key in name:
                k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
                dist = TUM_DISTORTION.get(key)
                k_from = f"the published {key} calibration (from the folder name {name!r})"
    if k is None:
        log.warn(
            f"{root}: no intrinsics: the folder name {name!r} does not name a TUM camera "
            "(rgbd_dataset_freiburg1/2/3_* or rgbd_bonn_*), so its calibration is unknown; "
            "pass --intrinsics fx,fy,cx,cy"
        )
    bonn = "rgbd_bonn" in name
    meta = {
        "source": "bonn" if bonn else "tum",
        "sequence": name,
        "depth_source": "16-bit PNG, 5000 = 1 m, 0 = missing",
        "depth_registered": "true",
        "association": "depth one-to-one and ground truth nearest within 20 ms (reader)",
        "pose_frame_note": (
            "Bonn ground truth is the mocap marker pose as given (no marker-to-camera transform)"
            if bonn
            else "ground truth is the colour camera's optical centre"
        ),
        "intrinsics": "none" if k is None else "fx fy cx cy " + describe(k),
    }
    rgb.sort(key=lambda e: e[0])
    depth.sort(key=lambda e: e[0])
    gt.sort(key=lambda e: e[0])
    events = heapq.merge(
        ((t, 0, f) for t, f in rgb), ((t, 1, f) for t, f in depth), ((t, 2, f) for t, f in gt)
    )
    lists = ("rgb.txt", "depth.txt", "groundtruth.txt")
    fit = FitChecker(log.warn)
    with Recorder(out, metadata=meta) as rec:
        log.start(out)
        gt_times = []
        for t, kind, fields in events:
            try:
                if _record(rec, root, t, kind, fields, k, dist, fit, k_from):
                    gt_times.append(t)
            except ValueError as exc:  # duplicate timestamps, unreadable images, bad poses
                raise ConvertError(
                    f"{root / lists[kind]}: entry at {t} ns ({' '.join(fields)}): {exc}"
                ) from None
        _tally(log, [t for t, _ in rgb], [t for t, _ in depth], gt_times, k is not None)
        if fit.note():
            log.note(fit.note())


def _tally(log: ConvertLog, rgb: list[int], depth: list[int], gt: list[int], has_k: bool) -> None:
    """Count per RGB frame what the reader will associate (depth one-to-one, nearest pose)."""
    a = np.asarray(rgb, np.int64)
    d = associate_one_to_one(a, np.asarray(depth, np.int64), ASSOCIATION_NS)
    g = np.asarray(gt, np.int64)
    for i, t in enumerate(rgb):
        has_pose = len(nearest_candidates(t, g, ASSOCIATION_NS)) > 0 if len(g) else False
        log.frame(depth=bool(d[i] >= 0), pose=has_pose, intrinsics=has_k)


def _record(
    rec: Recorder,
    root: Path,
    t: int,
    kind: int,
    fields: list[str],
    k: np.ndarray | None,
    dist: tuple[float, ...] | None,
    fit: FitChecker,
    k_from: str,
) -> bool:
    """Write one rgb.txt (kind 0), depth.txt (1) or groundtruth.txt (2) entry; True for a
    written (finite) pose. ``fit`` checks K (from ``k_from``) against each image size."""
    if kind == 0:
        data = image_bytes(root / fields[0])
        w, h = image_size(data)
        if k is not None:
            fit(k, w, h, k_from)
        rec.add_image(t, data)
        if k is not None:
            rec.add_intrinsics(t, k, w, h, dist)
    elif kind == 1:
        rec.add_depth(t, read_depth_png(root / fields[0], DEPTH_SCALE))
    else:
        p7 = np.array([float(v) for v in fields[:7]], dtype=np.float64)  # ValueError: bad pose
        if np.isfinite(p7).all():
            rec.add_pose(t, p7)
            return True
    return False
