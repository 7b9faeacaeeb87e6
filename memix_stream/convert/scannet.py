"""ScanNet v2, two layouts.

* **Export** (from ``.sens`` with SensorData): ``color/<i>.jpg``, ``depth/<i>.png``
  (uint16 mm, 0 invalid), ``pose/<i>.txt`` (4×4 camera-to-world; ``-inf``/``nan`` poses are
  left out, frame kept), ``intrinsic/intrinsic_color.txt`` (4×4; K of the colour image).
* **Eval subset** (CUT3R/TTT3R): ``color_<N>/frame_0000.jpg``, ``depth_<N>/frame_0000.png``
  and ``pose_<N>.txt`` with one flattened 4×4 (16 numbers; or 12 = 3×4) per line.

Colour JPEGs are stored unchanged (1296×968 in the export); depth keeps its own resolution
(640×480 in the export), recorded in the metadata with the depth intrinsics.
No timestamps: frame i is at ``i · round(1e9 / fps)`` ns (fps 30).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from memix_stream.convert.common import (
    ConvertError,
    frame_period_ns,
    image_bytes,
    natural_key,
    parse_intrinsics,
    read_depth_png,
    read_matrix,
    require_dir,
    text_lines,
)
from memix_stream.recorder import Recorder


def _pose_lines(path: Path) -> list[np.ndarray]:
    poses = []
    for i, line in enumerate(text_lines(path)):
        if not line.strip():
            continue
        try:
            v = np.array([float(x) for x in line.split()], dtype=np.float64)
        except ValueError:
            raise ConvertError(f"{path}: line {i + 1} is not numbers") from None
        if v.size not in (12, 16):
            raise ConvertError(f"{path}: line {i + 1} has {v.size} numbers, expected 12 or 16")
        m = np.eye(4)
        m[: v.size // 4] = v.reshape(-1, 4)
        poses.append(m)
    return poses


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: float = 30.0,
    intrinsics: str | None = None,
    subset: str | None = None,
    **_: object,
) -> int:
    """Convert one ScanNet scene directory; returns the frame count."""
    root = require_dir(src)
    k = parse_intrinsics(intrinsics)
    meta = {"source": "scannet", "sequence": root.name, "depth_source": "uint16 mm, 0 invalid"}
    if (root / "color").is_dir():
        colors = sorted(root.glob("color/*.jpg"), key=lambda p: natural_key(p.name))
        depth_of = {p.stem: p for p in root.glob("depth/*.png")}
        pose_of = {p.stem: p for p in root.glob("pose/*.txt")}
        if k is None and (root / "intrinsic/intrinsic_color.txt").is_file():
            k = read_matrix(root / "intrinsic/intrinsic_color.txt")[:3, :3]
        if (root / "intrinsic/intrinsic_depth.txt").is_file():
            kd = read_matrix(root / "intrinsic/intrinsic_depth.txt")[:3, :3]
            meta["depth_intrinsics"] = " ".join(f"{v:.17g}" for v in kd.ravel())
        items = [
            (c, depth_of.get(c.stem), read_matrix(pose_of[c.stem]) if c.stem in pose_of else None)
            for c in colors
        ]
        meta["layout"] = "export"
    else:
        subsets = sorted(
            (p.name[len("color_") :] for p in root.glob("color_*") if p.is_dir()), key=natural_key
        )
        if not subsets:
            raise ConvertError(
                f"{root}: neither color/ (export) nor color_<N>/ (eval subset) found"
            )
        # CUT3R's evaluation reads the 90-frame subset; else the shortest (numeric order)
        n = subset or ("90" if "90" in subsets else subsets[0])
        if n not in subsets:
            raise ConvertError(f"{root}: subset {n!r} not found (have {subsets})")
        colors = sorted((root / f"color_{n}").glob("*.jpg"), key=lambda p: natural_key(p.name))
        depth_dir = root / f"depth_{n}"
        poses = _pose_lines(root / f"pose_{n}.txt") if (root / f"pose_{n}.txt").is_file() else []
        if poses and len(poses) != len(colors):
            raise ConvertError(f"{root}/pose_{n}.txt: {len(poses)} poses for {len(colors)} images")
        items = [
            (c, depth_dir / f"{c.stem}.png" if (depth_dir / f"{c.stem}.png").is_file() else None,
             poses[i] if poses else None)
            for i, c in enumerate(colors)
        ]  # fmt: skip
        meta["layout"] = f"eval subset {n}"
    if not items:
        raise ConvertError(f"{root}: no colour images found")
    period = frame_period_ns(fps)
    meta["timestamps"] = f"frame_index * {period} ns (no timestamps in the dataset)"
    skipped = 0
    with Recorder(out, metadata=meta) as rec:
        for i, (color, depth, pose) in enumerate(items):
            t = i * period
            w, h = rec.add_image(t, image_bytes(color))
            if k is not None:
                rec.add_intrinsics(t, k, w, h)
            if depth is not None:
                rec.add_depth(t, read_depth_png(depth, 1000.0))
            if pose is not None and np.isfinite(pose).all():
                try:
                    rec.add_pose(t, pose)
                except ValueError as exc:
                    raise ConvertError(f"{root}: pose of {color.name} (frame {i}): {exc}") from None
            elif pose is not None:
                skipped += 1
        rec.metadata["poses_skipped_non_finite"] = str(skipped)
    return len(items)
