"""KITTI: raw drives, MonST3R's gathered eval copy, odometry sequences, the depth-selection folder.

Depth PNGs are uint16, depth = value / 256 m, 0 = invalid; one whose maximum is ≤ 255 is
rejected (an 8-bit save of a 16-bit map). ``camera`` picks ``image_02`` (left colour, default)
or ``image_03`` (right colour) where a layout has both.

* **Raw drive**: ``SRC = <date>/<date>_drive_XXXX_sync`` with ``<camera>/data/<frame>.png`` and
  ``<camera>/timestamps.txt`` (exact ns). Depth comes from ``--depth DIR`` (a folder of depth
  PNGs named like the images, or an annotated drive folder holding
  ``proj_depth/groundtruth/<camera>``) or ``SRC/proj_depth/groundtruth/<camera>``; frames
  without a depth file keep none. Intrinsics: ``P_rect_0X`` of ``calib_cam_to_cam.txt`` in
  SRC or its parent (the date directory). No poses.
* **Gathered** (MonST3R ``prepare_kitti.py``): ``SRC/image_gathered/<drive>_02/<frame>.png`` and
  ``SRC/groundtruth_depth_gathered/<drive>_02/<frame>.png``; ``--sequence`` picks the drive
  (default: the first, with a warning when there are several). Frame i is at
  ``i · round(1e9 / fps)`` ns (fps 10). No calibration, no poses.
* **Odometry** and **depth selection**: :mod:`memix_stream.convert.kitti_odometry`,
  :mod:`memix_stream.convert.kitti_selection`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from memix_stream.convert import kitti_odometry, kitti_selection
from memix_stream.convert.calibration import describe
from memix_stream.convert.common import (
    ConvertError,
    frame_period_ns,
    natural_key,
    parse_intrinsics,
    require_dir,
)
from memix_stream.convert.kitti_files import (
    calib_entries,
    camera_name,
    kitti_time_ns,
    projection,
    read_times,
)
from memix_stream.convert.kitti_write import write_stream
from memix_stream.convert.report import ConvertLog

__all__ = ["convert", "kitti_time_ns"]


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    log: ConvertLog,
    fps: float = 10.0,
    intrinsics: str | None = None,
    sequence: str | None = None,
    depth: str | None = None,
    camera: str | None = None,
    **_: object,
) -> None:
    """Convert one KITTI drive / odometry sequence / depth-selection drive (see the module)."""
    root = require_dir(src)
    cam = camera_name(camera)
    k = parse_intrinsics(intrinsics)
    if kitti_odometry.is_odometry(root):
        if depth:
            raise ConvertError(f"{root}: --depth is for raw drives; odometry has no depth maps")
        kitti_odometry.convert(root, Path(out), log, cam, k, sequence, fps)
    elif kitti_selection.is_selection(root):
        if depth:
            raise ConvertError(f"{root}: --depth is for raw drives; this folder has its own")
        kitti_selection.convert(root, Path(out), log, cam, k, sequence, fps)
    elif (root / cam / "data").is_dir():
        if sequence:
            raise ConvertError(f"{root}: is one raw drive; --sequence picks a drive elsewhere")
        _raw(root, Path(out), log, cam, k, depth, fps)
    elif (root / "image_gathered").is_dir():
        if depth:
            raise ConvertError(f"{root}: --depth is for raw drives; gathered has its own")
        _gathered(root, Path(out), log, k, sequence, fps, cam if camera else None)
    else:
        raise ConvertError(
            f"{root}: not a KITTI layout: found none of {cam}/data (raw drive), image_gathered/ "
            "(gathered eval copy), image_2/ + calib.txt or sequences/ (odometry), image/ + "
            "intrinsics/ (depth selection)"
        )


def _raw_calibration(root: Path, cam: str, log: ConvertLog) -> tuple[np.ndarray | None, str]:
    key = f"P_rect_0{cam[-1]}"
    looked = [root / "calib_cam_to_cam.txt", root.parent / "calib_cam_to_cam.txt"]
    for p in looked:
        if p.is_file():
            return projection(p, calib_entries(p), key)[:, :3].copy(), f"{p} {key}"
    log.warn(
        f"{looked[1]}: not found (nor {looked[0].name} in the drive folder): the stream has no "
        "intrinsics; put the date folder's calibration there or pass --intrinsics"
    )
    return None, ""


def _depth_dir(root: Path, cam: str, depth: str | None) -> Path | None:
    """The folder of depth maps for a raw drive (None: looked for, not found)."""
    if depth is None:
        d = root / "proj_depth" / "groundtruth" / cam
        return d if d.is_dir() else None
    d = Path(depth).resolve()
    if (d / "proj_depth" / "groundtruth" / cam).is_dir():
        d = d / "proj_depth" / "groundtruth" / cam
    if not d.is_dir():
        raise ConvertError(f"--depth {depth}: not a directory")
    return d


def _raw(
    root: Path,
    out: Path,
    log: ConvertLog,
    cam: str,
    k: np.ndarray | None,
    depth: str | None,
    fps: float,
) -> None:
    images = sorted((root / cam / "data").glob("*.png"), key=lambda p: natural_key(p.name))
    if not images:
        raise ConvertError(f"{root / cam / 'data'}: no .png images")
    ts_file = root / cam / "timestamps.txt"
    if ts_file.is_file():
        times = read_times(ts_file, len(images), kitti_time_ns)
        stamps = f"{cam}/timestamps.txt (exact ns)"
    else:
        period = frame_period_ns(fps)
        times = [i * period for i in range(len(images))]
        stamps = f"frame_index * {period} ns"
        log.warn(f"{ts_file}: not found, frames are {period} ns apart ({fps:g} fps)")
    k_from = "--intrinsics"
    if k is None:
        k, k_from = _raw_calibration(root, cam, log)
    ddir = _depth_dir(root, cam, depth)
    depths = [ddir / p.name if ddir and (ddir / p.name).is_file() else None for p in images]
    if ddir is None:
        log.warn(
            f"{root / 'proj_depth' / 'groundtruth' / cam}: not found, the stream has no depth "
            "(point --depth at data_depth_annotated/<split>/<drive>)"
        )
    elif not any(depths):
        raise ConvertError(
            f"{ddir}: holds no depth map named like the {cam} images ({images[0].name} …); "
            "--depth must be the drive's proj_depth/groundtruth/" + cam + " folder"
        )
    meta = {
        "source": "kitti",
        "sequence": root.name,
        "layout": "raw",
        "camera": cam,
        "depth_source": "none"
        if ddir is None
        else f"{ddir} (uint16 PNG, value / 256 m, 0 invalid)",
        "depth_registered": "true",
        "poses": "none",
        "timestamps": stamps,
        "intrinsics": "none" if k is None else f"{k_from}: fx fy cx cy {describe(k)}",
    }
    write_stream(out, log, meta, times, images, depths, [k] * len(images), k_from)


def _gathered(
    root: Path,
    out: Path,
    log: ConvertLog,
    k: np.ndarray | None,
    sequence: str | None,
    fps: float,
    cam: str | None,
) -> None:
    """``image_gathered/<drive>_0X``: ``sequence`` names the folder, with or without the
    camera suffix; an explicit ``cam`` keeps only that camera's folders."""
    gathered = root / "image_gathered"
    drives = sorted(p.name for p in gathered.iterdir() if p.is_dir())
    if cam is not None:
        drives = [d for d in drives if d.endswith(f"_{cam[-2:]}")]
    if sequence and sequence not in drives and f"{sequence}_{(cam or 'image_02')[-2:]}" in drives:
        sequence = f"{sequence}_{(cam or 'image_02')[-2:]}"
    if not drives:
        which = f"{cam} drive folders (<drive>_{cam[-2:]})" if cam else "drive folders"
        raise ConvertError(f"{gathered}: no {which}")
    name = sequence or drives[0]
    if name not in drives:
        raise ConvertError(f"{gathered}: drive {name!r} not found (have {drives})")
    if sequence is None and len(drives) > 1:
        log.warn(
            f"{gathered}: {len(drives)} drives, converting the first ({name}); "
            "--sequence picks another"
        )
    images = sorted((gathered / name).glob("*.png"), key=lambda p: natural_key(p.name))
    if not images:
        raise ConvertError(f"{gathered / name}: no .png images")
    ddir = root / "groundtruth_depth_gathered" / name
    depths = [ddir / p.name if (ddir / p.name).is_file() else None for p in images]
    if not any(depths):
        log.warn(f"{ddir}: no depth maps named like the images, the stream has no depth")
    if k is None:
        log.warn(
            f"{root}: the gathered layout holds no calibration, the stream has no intrinsics; "
            "pass --intrinsics (the cropped K of depth_selection/val_selection_cropped/intrinsics)"
        )
    period = frame_period_ns(fps)
    meta = {
        "source": "kitti",
        "sequence": name,
        "layout": "gathered",
        "depth_source": "uint16 PNG, value / 256 m, 0 invalid",
        "depth_registered": "true",
        "poses": "none",
        "timestamps": f"frame_index * {period} ns",
        "intrinsics": "none" if k is None else f"--intrinsics: fx fy cx cy {describe(k)}",
    }
    times = [i * period for i in range(len(images))]
    write_stream(out, log, meta, times, images, depths, [k] * len(images), "--intrinsics")
