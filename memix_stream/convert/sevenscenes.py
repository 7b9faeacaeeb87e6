"""Microsoft 7-Scenes: ``seq-XX/frame-000000.{color.png, depth.png | depth.proj.png, pose.txt}``.

* ``depth.proj.png`` (SimpleRecon's depth re-projected into the colour camera, mm, 0 invalid)
  is used when present, with the colour intrinsics CUT3R/TTT3R use: f = 525, c = (320, 240).
* Otherwise the raw ``depth.png`` (mm, 65535 invalid → 0), which is *not* registered to the
  colour image: the metadata says ``depth_registered: false`` and gives the depth camera's
  ``depth_intrinsics`` (f = 585, c = (320, 240)). The colour frames keep the colour K either
  way (K describes the image it comes with).
* The depth source is chosen for the sequence (``depth.proj.png`` if any frame has one, else
  ``depth.png``); a frame without that file has no depth (``depth_missing`` counts them).
* ``pose.txt``: 4×4 camera-to-world; non-finite poses are left out (frame kept, pose None).
* No timestamps: frame i is at ``i · round(1e9 / fps)`` ns (fps 30).
"""

from __future__ import annotations

import os

import numpy as np

from memix_stream.convert.common import (
    ConvertError,
    frame_period_ns,
    image_bytes,
    parse_intrinsics,
    read_depth_png,
    read_matrix,
    require_dir,
)
from memix_stream.recorder import Recorder

K_COLOR = np.array([[525.0, 0.0, 320.0], [0.0, 525.0, 240.0], [0.0, 0.0, 1.0]])
K_DEPTH = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: float = 30.0,
    intrinsics: str | None = None,
    **_: object,
) -> int:
    """Convert one 7-Scenes sequence directory (``<scene>/seq-XX``); returns the frame count."""
    root = require_dir(src)
    colors = sorted(root.glob("frame-*.color.png"))
    if not colors:
        raise ConvertError(
            f"{root}: no frame-XXXXXX.color.png files (is this a 7-Scenes seq-XX dir?)"
        )
    stems = [c.name[: -len(".color.png")] for c in colors]
    proj = any((root / f"{s}.depth.proj.png").is_file() for s in stems)
    raw = not proj and any((root / f"{s}.depth.png").is_file() for s in stems)
    suffix = ".depth.proj.png" if proj else ".depth.png"
    k = parse_intrinsics(intrinsics)
    if k is None:
        k = K_COLOR
    period = frame_period_ns(fps)
    meta = {
        "source": "7scenes",
        "sequence": f"{root.parent.name}/{root.name}",
        "depth_source": "depth.proj.png (mm, 0 invalid)"
        if proj
        else "depth.png (mm, 65535 invalid)"
        if raw
        else "none",
        "depth_registered": "true" if proj else "false" if raw else "n/a",
        "timestamps": f"frame_index * {period} ns (no timestamps in the dataset)",
    }
    if raw:
        meta["depth_intrinsics"] = " ".join(f"{v:g}" for v in K_DEPTH.ravel())
    skipped = missing = 0
    with Recorder(out, metadata=meta) as rec:
        for i, stem in enumerate(stems):
            t = i * period
            data = image_bytes(root / f"{stem}.color.png")
            w, h = rec.add_image(t, data)
            rec.add_intrinsics(t, k, w, h)
            depth_path = root / f"{stem}{suffix}"
            if (proj or raw) and depth_path.is_file():
                rec.add_depth(t, read_depth_png(depth_path, 1000.0, invalid=65535))
            elif proj or raw:
                missing += 1
            pose_path = root / f"{stem}.pose.txt"
            if pose_path.is_file():
                pose = read_matrix(pose_path)
                if np.isfinite(pose).all():
                    try:
                        rec.add_pose(t, pose)
                    except ValueError as exc:
                        raise ConvertError(f"{pose_path}: {exc}") from None
                else:
                    skipped += 1
        rec.metadata["poses_skipped_non_finite"] = str(skipped)
        rec.metadata["depth_missing"] = str(missing)
    return len(stems)
