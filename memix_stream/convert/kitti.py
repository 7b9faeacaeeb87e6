"""KITTI depth (no poses): annotated depth PNGs are uint16, depth = value / 256 m, 0 = invalid.

Two layouts:

* **Raw drive**: ``SRC = <date>_drive_XXXX_sync`` with ``image_02/data/<frame>.png`` and
  ``image_02/timestamps.txt`` (exact ns). Depth comes from ``--depth DIR`` or
  ``SRC/proj_depth/groundtruth/image_02`` (the ``data_depth_annotated`` tree, same file names;
  frames without depth keep none). Intrinsics: ``P_rect_02`` of ``calib_cam_to_cam.txt`` in
  SRC or its parent (the date directory).
* **Gathered** (MonST3R ``prepare_kitti.py``): ``SRC/image_gathered/<drive>_02/<frame>.png`` and
  ``SRC/groundtruth_depth_gathered/<drive>_02/<frame>.png``; ``--sequence`` picks the drive
  (default: the first). Frame i is at ``i · round(1e9 / fps)`` ns (fps 10).

A depth PNG whose maximum is ≤ 255 is rejected (an 8-bit save of a 16-bit map).
"""

from __future__ import annotations

import datetime as dt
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
    require_dir,
    seconds_to_ns,
    text_lines,
)
from memix_stream.recorder import Recorder


def kitti_time_ns(text: str) -> int:
    """``"2011-09-26 13:02:25.964389445"`` (UTC) → exact integer ns since the epoch."""
    s = text.strip()
    try:
        day, clock = s.split(" ")
        hms, _, frac = clock.partition(".")
        base = dt.datetime.strptime(f"{day} {hms}", "%Y-%m-%d %H:%M:%S").replace(
            tzinfo=dt.timezone.utc
        )
    except ValueError:
        raise ConvertError(f"bad KITTI timestamp {text!r}") from None
    return seconds_to_ns(f"{int(base.timestamp())}.{frac or '0'}")


def _depth(path: Path) -> np.ndarray:
    d = read_depth_png(path, 256.0)
    if float(d.max()) * 256.0 <= 255.0:
        raise ConvertError(f"{path}: maximum value ≤ 255, looks like an 8-bit save of 16-bit depth")
    return d


def _calib(root: Path) -> np.ndarray | None:
    for p in (root / "calib_cam_to_cam.txt", root.parent / "calib_cam_to_cam.txt"):
        if p.is_file():
            for line in text_lines(p):
                if line.startswith("P_rect_02:"):
                    try:
                        v = np.array([float(x) for x in line.split(":", 1)[1].split()])
                        return v.reshape(3, 4)[:, :3].copy()
                    except ValueError:
                        raise ConvertError(f"{p}: P_rect_02 is not 12 numbers: {line!r}") from None
    return None


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: float = 10.0,
    intrinsics: str | None = None,
    sequence: str | None = None,
    depth: str | None = None,
    **_: object,
) -> int:
    """Convert one KITTI drive; returns the frame count."""
    root = require_dir(src)
    k = parse_intrinsics(intrinsics)
    meta = {
        "source": "kitti",
        "depth_source": "uint16 PNG, value / 256 m, 0 invalid",
        "poses": "none",
    }
    if (root / "image_02" / "data").is_dir():
        images = sorted(
            (root / "image_02" / "data").glob("*.png"), key=lambda p: natural_key(p.name)
        )
        ts_file = root / "image_02" / "timestamps.txt"
        if ts_file.is_file():
            lines = [ln for ln in text_lines(ts_file) if ln.strip()]
            if len(lines) != len(images):
                raise ConvertError(f"{ts_file}: {len(lines)} timestamps for {len(images)} images")
            times = []
            for i, ln in enumerate(lines):
                try:
                    times.append(kitti_time_ns(ln))
                except ConvertError as exc:
                    raise ConvertError(f"{ts_file}: line {i + 1}: {exc}") from None
        else:
            times = [i * frame_period_ns(fps) for i in range(len(images))]
        ddir = Path(depth) if depth else root / "proj_depth" / "groundtruth" / "image_02"
        depths = [ddir / p.name if (ddir / p.name).is_file() else None for p in images]
        k = k if k is not None else _calib(root)
        meta.update(sequence=root.name, layout="raw")
    else:
        gathered = root / "image_gathered"
        if not gathered.is_dir():
            raise ConvertError(
                f"{root}: neither image_02/data (raw drive) nor image_gathered/ found"
            )
        drives = sorted(p.name for p in gathered.iterdir() if p.is_dir())
        name = sequence or (drives[0] if drives else None)
        if name not in drives:
            raise ConvertError(f"{gathered}: drive {name!r} not found (have {drives})")
        images = sorted((gathered / name).glob("*.png"), key=lambda p: natural_key(p.name))
        ddir = root / "groundtruth_depth_gathered" / name
        depths = [ddir / p.name if (ddir / p.name).is_file() else None for p in images]
        times = [i * frame_period_ns(fps) for i in range(len(images))]
        meta.update(
            sequence=name, layout="gathered", timestamps=f"frame_index * {frame_period_ns(fps)} ns"
        )
    if not images:
        raise ConvertError(f"{root}: no images found")
    with Recorder(out, metadata=meta) as rec:
        for t, img, dpath in zip(times, images, depths):
            w, h = rec.add_image(t, image_bytes(img))
            if k is not None:
                rec.add_intrinsics(t, k, w, h)
            if dpath is not None:
                rec.add_depth(t, _depth(dpath))
    return len(images)
