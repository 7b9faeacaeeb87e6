"""Helpers shared by the dataset converters: exact time parsing, 16-bit PNG depth, text poses."""

from __future__ import annotations

import decimal
import io
import os
import re
from pathlib import Path

import numpy as np

from memix_stream.errors import StreamError


class ConvertError(StreamError):
    """A dataset directory does not have the expected layout or content."""


def seconds_to_ns(text: str) -> int:
    """Exact integer ns from a decimal seconds string (``"1305031102.175304"``, or with an
    exponent as KITTI odometry's ``times.txt`` writes them: ``"1.036223e-01"``); no floats."""
    s = text.strip()
    if re.fullmatch(r"\d+(?:\.\d*)?[eE][+-]?\d+", s):
        ns = decimal.Decimal(s).scaleb(9)
        if ns != ns.to_integral_value():
            raise ValueError(f"{text!r} has sub-nanosecond digits")
        return int(ns)
    m = re.fullmatch(r"(\d+)(?:\.(\d*))?", s)
    if m is None:
        raise ValueError(f"{text!r} is not a non-negative decimal number of seconds")
    frac = (m.group(2) or "")[:9].ljust(9, "0")
    if len(m.group(2) or "") > 9 and set(m.group(2)[9:]) - {"0"}:
        raise ValueError(f"{text!r} has sub-nanosecond digits")
    return int(m.group(1)) * 1_000_000_000 + int(frac)


def text_lines(path: Path) -> list[str]:
    """The lines of a dataset text file (any line ending). Data lines must be UTF-8; a ``#``
    comment may hold other bytes (a Latin-1 author name), which are kept as Latin-1."""
    lines = []
    for i, raw in enumerate(path.read_bytes().splitlines(), start=1):
        try:
            lines.append(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            if raw.lstrip().startswith(b"#"):
                lines.append(raw.decode("latin-1"))
                continue
            raise ConvertError(
                f"{path}:{i}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at column "
                f"{exc.start + 1}); dataset lists are plain ASCII numbers and file names"
            ) from None
    return lines


def read_list(path: Path) -> list[list[str]]:
    """Non-comment, non-blank lines of a whitespace-separated text file, split into fields."""
    if not path.is_file():
        raise ConvertError(f"{path}: file not found")
    rows = []
    for line in text_lines(path):
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append(line.replace(",", " ").split())
    return rows


def read_depth_png(path: Path, scale: float, invalid: int | None = None) -> np.ndarray:
    """[H, W] float32 metres from a 16-bit PNG holding ``value = metres * scale``.

    ``0`` (and ``invalid`` if given) become 0 = invalid. Raises ConvertError for 8-bit files.
    """
    from PIL import Image

    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except (OSError, ValueError, SyntaxError) as exc:  # missing, truncated, not an image
        raise ConvertError(f"{path}: cannot read a depth PNG ({exc})") from None
    if arr.dtype == np.uint8 or arr.ndim != 2:
        raise ConvertError(
            f"{path}: depth must be a single-channel 16-bit PNG, got {arr.dtype} {arr.shape}"
        )
    raw = arr.astype(np.uint16, copy=False)
    d = raw.astype(np.float32) / np.float32(scale)
    if invalid is not None:
        d[raw == invalid] = 0.0
    return d


_EXIF_ORIENTATION = 0x0112


def image_bytes(path: Path) -> bytes:
    """The file's bytes (PNG/JPEG are stored unchanged, never re-encoded); ConvertError
    naming the file if it is missing or not a PNG, JPEG or WebP image, or if its EXIF
    orientation tag asks viewers to rotate or mirror it (stored unchanged, readers would
    disagree on which way up the frame is)."""
    from memix_stream.imaging import image_format

    if not path.is_file():
        raise ConvertError(f"{path}: image file not found")
    from PIL import Image

    data = path.read_bytes()
    try:
        image_format(data)
        with Image.open(io.BytesIO(data)) as im:  # the header must parse (pixels are not read)
            orientation = im.getexif().get(_EXIF_ORIENTATION, 1)
    except ValueError as exc:
        raise ConvertError(f"{path}: {exc}") from None
    except Exception as exc:  # PIL raises assorted errors on a damaged header
        raise ConvertError(f"{path}: not a readable image ({type(exc).__name__})") from None
    if orientation not in (0, 1):  # 0: unset; 1: stored the way up it is shown
        raise ConvertError(
            f"{path}: EXIF orientation {orientation}: viewers rotate or mirror this image, "
            "but its pixels (which the stream stores unchanged) are not, so the frame would "
            "be another way up than it looks; rotate the pixels first (e.g. `exiftran -ai`, "
            "or Pillow's ImageOps.exif_transpose) and convert again"
        )
    return data


def image_size(data: bytes) -> tuple[int, int]:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return im.size


def read_matrix(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """A whitespace-separated float matrix text file."""
    try:
        vals = np.array([float(v) for v in path.read_text().split()], dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise ConvertError(f"{path}: cannot read a {shape[0]}x{shape[1]} matrix ({exc})") from None
    if vals.size != shape[0] * shape[1]:
        raise ConvertError(f"{path}: expected {shape[0] * shape[1]} numbers, found {vals.size}")
    return vals.reshape(shape)


def natural_key(name: str) -> list[object]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]


def parse_intrinsics(text: str | None) -> np.ndarray | None:
    """``"fx,fy,cx,cy"`` → K [3, 3]."""
    if text is None:
        return None
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise ConvertError(f"--intrinsics must be 'fx,fy,cx,cy', got {text!r}") from None
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise ConvertError(
            f"--intrinsics must be finite 'fx,fy,cx,cy' with fx, fy > 0 (pixels), got {text!r}"
        )
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def frame_period_ns(fps: float) -> int:
    """Whole nanoseconds between frames at ``fps`` (at least 1 ns)."""
    if not fps > 0 or not np.isfinite(fps) or round(1e9 / fps) < 1:
        raise ConvertError(f"fps must be a finite number in (0, 2e9], got {fps}")
    return round(1e9 / fps)


def require_dir(path: str | os.PathLike) -> Path:
    """``path`` made absolute and normalised (``"."`` → the folder itself, so its name and
    parent are real), or ConvertError if it is not a directory. Symbolic links are kept, not
    followed: a link's name (which may name the camera, as TUM folder names do) stays."""
    p = Path(path)
    if not p.is_dir():
        raise ConvertError(f"{p}: not a directory")
    return Path(os.path.abspath(p))
