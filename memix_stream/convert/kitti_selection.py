"""KITTI depth-selection benchmark folders (``data_depth_selection``):

* ``depth_selection/val_selection_cropped/{image, groundtruth_depth, velodyne_raw, intrinsics}``
  with ``<drive>_image_<frame>_image_0X.png``, ``<drive>_groundtruth_depth_<frame>_image_0X.png``
  and ``<drive>_image_<frame>_image_0X.txt`` (K: nine numbers, row-major 3×3, for the cropped
  image); ``--sequence`` picks the drive (default: the first, with a warning when there are
  several), ``--camera`` image_02 / image_03.
* ``test_depth_completion_anonymous`` / ``test_depth_prediction_anonymous``: ``image/`` and
  ``intrinsics/`` with anonymous ``0000000000.png`` / ``.txt`` names, no ground-truth depth.

Frame ``<frame>`` is at ``frame · round(1e9 / fps)`` ns (fps 10, the drives' rate; the
selection skips frames, so their times keep the gaps). Anonymous frames are at
``index · round(1e9 / fps)``. ``velodyne_raw`` (sparse input depth) is not ground truth and
is not read.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from memix_stream.convert.common import ConvertError, frame_period_ns, read_matrix
from memix_stream.convert.kitti_write import write_stream
from memix_stream.convert.report import ConvertLog

_NAMED = re.compile(
    r"(?P<drive>.+_drive_\d{4}_sync)_image_(?P<frame>\d+)_(?P<cam>image_0[23])\.png"
)
_ANON = re.compile(r"(?P<frame>\d+)\.png")


def is_selection(root: Path) -> bool:
    """A depth-selection folder: ``image/`` and ``intrinsics/`` side by side."""
    return (root / "image").is_dir() and (root / "intrinsics").is_dir()


def convert(
    root: Path,
    out: Path,
    log: ConvertLog,
    cam: str,
    k: np.ndarray | None,
    sequence: str | None,
    fps: float,
) -> None:
    """Convert one drive (or the anonymous test frames) of a depth-selection folder."""
    period = frame_period_ns(fps)
    named: dict[str, list[tuple[int, Path]]] = {}
    anon: list[tuple[int, Path]] = []
    for p in (root / "image").glob("*.png"):
        if m := _NAMED.fullmatch(p.name):
            if m["cam"] == cam:
                named.setdefault(m["drive"], []).append((int(m["frame"]), p))
        elif m := _ANON.fullmatch(p.name):
            anon.append((int(m["frame"]), p))
        else:
            raise ConvertError(
                f"{p}: not a depth-selection image name (<drive>_image_<frame>_{cam}.png or "
                "<frame>.png)"
            )
    if named:
        drives = sorted(named)
        name = sequence or drives[0]
        if name not in named:
            raise ConvertError(
                f"{root / 'image'}: drive {name!r} has no {cam} images (have {drives})"
            )
        if sequence is None and len(drives) > 1:
            log.warn(
                f"{root / 'image'}: {len(drives)} drives, converting the first ({name}); "
                "--sequence picks another"
            )
        frames = sorted(named[name])
        times = [n * period for n, _ in frames]
        images = [p for _, p in frames]
        depth_names = [p.name.replace("_image_", "_groundtruth_depth_", 1) for p in images]
        stamps = f"frame number * {period} ns"
    elif anon:
        if sequence:
            raise ConvertError(f"{root / 'image'}: anonymous frames have no drive to pick")
        frames = sorted(anon)
        times = [i * period for i in range(len(frames))]
        images = [p for _, p in frames]
        depth_names = [p.name for p in images]
        name = root.name
        stamps = f"frame_index * {period} ns"
    else:
        raise ConvertError(f"{root / 'image'}: no {cam} .png images")
    gt_dir = root / "groundtruth_depth"
    depths = [gt_dir / n if (gt_dir / n).is_file() else None for n in depth_names]
    if not any(depths):
        log.warn(f"{gt_dir / depth_names[0]}: not found, the stream has no depth")
    if k is not None:
        ks = [k] * len(images)
        k_from: str | list[str] = "--intrinsics"
    else:
        k_files = [root / "intrinsics" / f"{p.stem}.txt" for p in images]
        lacking = [f for f in k_files if not f.is_file()]
        if lacking:
            raise ConvertError(f"{lacking[0]}: not found ({len(lacking)} image(s) lack their K)")
        ks = [read_matrix(f, (3, 3)) for f in k_files]
        k_from = [str(f) for f in k_files]
    meta = {
        "source": "kitti",
        "sequence": name,
        "layout": f"depth selection ({root.name})",
        "camera": cam,
        "depth_source": "groundtruth_depth/ (uint16 PNG, value / 256 m, 0 invalid)",
        "depth_registered": "true",
        "poses": "none",
        "timestamps": stamps,
        "intrinsics": "--intrinsics" if k is not None else "intrinsics/<image name>.txt per frame",
    }
    write_stream(out, log, meta, times, images, depths, ks, k_from)
