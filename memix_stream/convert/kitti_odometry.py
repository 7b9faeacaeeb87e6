"""KITTI odometry: ``dataset/sequences/NN/{image_2, image_3, calib.txt, times.txt}`` and
``dataset/poses/NN.txt``.

* SRC is ``dataset/sequences/NN``, or ``dataset`` (or ``dataset/sequences``) with
  ``--sequence NN``.
* ``times.txt``: seconds since the sequence start, one line per image (``1.036223e-01``),
  parsed exactly; without it frame i is at ``i · round(1e9 / fps)`` ns.
* ``calib.txt``: ``P0:`` … ``P3:`` rectified 3×4 projections (12 numbers), ``Tr:``. The colour
  frames carry ``K`` = the left 3×3 of ``P2`` (``image_2``, default) or ``P3`` (``image_3``).
* ``poses/NN.txt`` (sequences 00-10 only): one row-major 3×4 per line, the pose of the left
  grayscale camera (cam0) in the first frame's cam0 frame, i.e. camera-to-world with the world
  = cam0 at frame 0. The rectified cameras share cam0's rotation and sit at ``−t`` from it,
  ``t = K⁻¹ P[:, 3]``; each frame's pose is that of the colour camera it carries:
  ``T_world_camX = T_world_cam0 · [I | −t_X]`` (world unchanged).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from memix_stream.convert.calibration import describe
from memix_stream.convert.common import (
    ConvertError,
    frame_period_ns,
    natural_key,
    seconds_to_ns,
    text_lines,
)
from memix_stream.convert.kitti_files import baseline_offset, calib_entries, projection, read_times
from memix_stream.convert.kitti_write import write_stream
from memix_stream.convert.report import ConvertLog

FOLDERS = {"image_02": "image_2", "image_03": "image_3"}


def is_odometry(root: Path) -> bool:
    """An odometry sequence folder (``image_2``/``image_3`` beside ``calib.txt`` or
    ``times.txt``), or a folder holding ``sequences/`` or sequence folders."""
    marker = (root / "calib.txt").is_file() or (root / "times.txt").is_file()
    if marker and any((root / f).is_dir() for f in FOLDERS.values()):
        return True
    return (root / "sequences").is_dir() or (
        root.name == "sequences" and any(re.fullmatch(r"\d+", p.name) for p in root.iterdir())
    )


def _sequence_dir(root: Path, sequence: str | None) -> Path:
    if any((root / f).is_dir() for f in FOLDERS.values()):
        if sequence and sequence != root.name:
            raise ConvertError(f"{root}: is sequence {root.name}, but --sequence asks {sequence}")
        return root
    seqs = root if root.name == "sequences" else root / "sequences"
    have = sorted((p.name for p in seqs.iterdir() if p.is_dir()), key=natural_key)
    if sequence is None:
        raise ConvertError(f"{seqs}: holds sequences {', '.join(have)}; --sequence picks one")
    name = sequence.zfill(2) if sequence.isdigit() else sequence
    if name not in have:
        raise ConvertError(f"{seqs}: sequence {sequence!r} not found (have {', '.join(have)})")
    return seqs / name


def _poses(path: Path, count: int) -> list[np.ndarray]:
    rows = [ln for ln in text_lines(path) if ln.strip()]
    if len(rows) != count:
        raise ConvertError(f"{path}: {len(rows)} poses for {count} images")
    out = []
    for i, line in enumerate(rows, start=1):
        try:
            v = np.array([float(x) for x in line.split()], dtype=np.float64)
        except ValueError:
            raise ConvertError(f"{path}: line {i} is not numbers") from None
        if v.size != 12 or not np.isfinite(v).all():
            raise ConvertError(f"{path}: line {i}: expected 12 finite numbers (a 3x4 pose)")
        m = np.eye(4)
        m[:3] = v.reshape(3, 4)
        out.append(m)
    return out


def convert(
    root: Path,
    out: Path,
    log: ConvertLog,
    cam: str,
    k: np.ndarray | None,
    sequence: str | None,
    fps: float,
) -> None:
    """Convert one odometry sequence's ``image_2`` (or ``image_3``) with calib, times, poses."""
    seq = _sequence_dir(root, sequence)
    folder = seq / FOLDERS[cam]
    images = (
        sorted(folder.glob("*.png"), key=lambda p: natural_key(p.name)) if folder.is_dir() else []
    )
    if not images:
        raise ConvertError(f"{folder}: no .png images (odometry colour images, {cam})")
    times_path = seq / "times.txt"
    if times_path.is_file():
        times = read_times(times_path, len(images), seconds_to_ns)
        stamps = "times.txt (seconds from the sequence start, exact ns)"
    else:
        period = frame_period_ns(fps)
        times = [i * period for i in range(len(images))]
        stamps = f"frame_index * {period} ns"
        log.warn(f"{times_path}: not found, frames are {period} ns apart ({fps:g} fps)")
    calib = seq / "calib.txt"
    key = "P" + cam[-1]
    p_cam = None
    if calib.is_file():
        p_cam = projection(calib, calib_entries(calib), key)
    k_from = "--intrinsics"
    if k is None and p_cam is not None:
        k, k_from = p_cam[:, :3].copy(), f"{calib} {key}"
    elif k is None:
        log.warn(f"{calib}: not found, the stream has no intrinsics; pass --intrinsics")
    pose_path = seq.parent.parent / "poses" / f"{seq.name}.txt"
    poses = None
    if not pose_path.is_file():
        log.warn(f"{pose_path}: not found, the stream has no poses (KITTI gives 00-10 only)")
    elif p_cam is None:
        log.warn(f"{calib}: not found, so the poses in {pose_path} cannot be moved to {cam}")
    else:
        offset = np.eye(4)
        offset[:3, 3] = -baseline_offset(p_cam)
        poses = [p @ offset for p in _poses(pose_path, len(images))]
    meta = {
        "source": "kitti",
        "sequence": seq.name,
        "layout": "odometry",
        "camera": cam,
        "depth_source": "none (odometry has no depth maps)",
        "poses": str(pose_path) if poses is not None else "none",
        "pose_frame_note": (
            f"world = the left grayscale camera (cam0) at frame 0; poses are {cam}'s optical "
            f"centre (cam0 pose times the {key} baseline offset from calib.txt)"
        ),
        "timestamps": stamps,
        "intrinsics": "none" if k is None else f"{k_from}: fx fy cx cy {describe(k)}",
    }
    write_stream(
        out, log, meta, times, images, [None] * len(images), [k] * len(images), k_from, poses
    )
