"""Readers for KITTI's files shared by the KITTI layouts: timestamps, depth PNGs, calibration."""

from __future__ import annotations

import datetime as dt
import itertools
from pathlib import Path

import numpy as np

from memix_stream.convert.common import ConvertError, read_depth_png, seconds_to_ns, text_lines

CAMERAS = {"image_02": "2", "image_03": "3"}
"""The colour cameras: left (``image_02``, default) and right (``image_03``) → KITTI index."""


def camera_name(camera: str | None) -> str:
    """``"image_02"`` (default) or ``"image_03"``; also accepts ``"2"``, ``"image_2"``, …"""
    if camera is None:
        return "image_02"
    c = str(camera).strip()
    for name, idx in CAMERAS.items():
        if c in (name, idx, f"0{idx}", f"image_{idx}"):
            return name
    raise ConvertError(
        f"--camera must be image_02 (left colour) or image_03 (right), got {camera!r}"
    )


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


def read_times(path: Path, count: int, parse) -> list[int]:
    """One timestamp per non-blank line of ``path`` (``parse`` → ns), exactly ``count`` of them."""
    lines = [ln for ln in text_lines(path) if ln.strip()]
    if len(lines) != count:
        raise ConvertError(f"{path}: {len(lines)} timestamps for {count} images")
    times = []
    for i, ln in enumerate(lines):
        try:
            times.append(parse(ln))
        except (ConvertError, ValueError) as exc:
            raise ConvertError(f"{path}: line {i + 1}: {exc}") from None
    if any(b <= a for a, b in itertools.pairwise(times)):
        i = next(i for i, (a, b) in enumerate(itertools.pairwise(times)) if b <= a)
        raise ConvertError(f"{path}: line {i + 2}: time does not increase")
    return times


def read_depth(path: Path) -> np.ndarray:
    """[H, W] float32 metres of a KITTI depth PNG (uint16, value / 256 m, 0 invalid)."""
    d = read_depth_png(path, 256.0)
    if float(d.max()) * 256.0 <= 255.0:
        raise ConvertError(f"{path}: maximum value ≤ 255, looks like an 8-bit save of 16-bit depth")
    return d


def calib_entries(path: Path) -> dict[str, np.ndarray]:
    """``key: numbers`` lines of a KITTI calibration text file (lines that are not all numbers,
    such as ``calib_time: 09-Jan-2012 13:57:47``, are skipped)."""
    out = {}
    for line in text_lines(path):
        key, sep, rest = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array([float(x) for x in rest.split()], dtype=np.float64)
        except ValueError:
            continue
    return out


def projection(path: Path, entries: dict[str, np.ndarray], key: str) -> np.ndarray:
    """The 3×4 projection matrix ``key`` (``P_rect_02``, ``P2``, …) of a calibration file."""
    v = entries.get(key)
    if v is None:
        raise ConvertError(f"{path}: no {key} line")
    if v.size != 12:
        raise ConvertError(f"{path}: {key} is not 12 numbers (found {v.size})")
    return v.reshape(3, 4)


def baseline_offset(p: np.ndarray) -> np.ndarray:
    """``t`` [3] with ``x_cam = x_ref + t`` for a rectified projection ``P = K [I | t]``."""
    return np.linalg.solve(p[:, :3], p[:, 3])
