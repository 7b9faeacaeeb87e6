"""Pixel conversions: decoded image records → numpy arrays in memix conventions.

Colour images come out as [H, W, 3] uint8 RGB; depth as [H, W] float32 metres with
0 or NaN meaning invalid (16-bit depth is millimetres per REP 118, 0 = invalid).
"""

from __future__ import annotations

import io

import numpy as np

from memix_stream.errors import DecodeError, UnsupportedEncodingError
from memix_stream.messages import CompressedMsg, ImageMsg

# encoding → (channels, numpy dtype, channel order)
_COLOR = {
    "rgb8": (3, "u1", "rgb"),
    "bgr8": (3, "u1", "bgr"),
    "8UC3": (3, "u1", "bgr"),
    "rgba8": (4, "u1", "rgb"),
    "bgra8": (4, "u1", "bgr"),
    "8UC4": (4, "u1", "bgr"),
    "mono8": (1, "u1", "mono"),
    "8UC1": (1, "u1", "mono"),
    "rgb16": (3, "u2", "rgb"),
    "bgr16": (3, "u2", "bgr"),
    "mono16": (1, "u2", "mono"),
}
_DEPTH = {"32FC1": ("f4", 1.0), "64FC1": ("f8", 1.0), "16UC1": ("u2", 1e-3), "mono16": ("u2", 1e-3)}
COLOR_ENCODINGS = frozenset(k for k in _COLOR if k != "mono16")
DEPTH_ENCODINGS = frozenset(_DEPTH)


def _plane(m: ImageMsg, channels: int, dtype: str) -> np.ndarray:
    item = np.dtype(dtype).itemsize
    row = m.width * channels * item
    if m.height <= 0 or m.width <= 0:
        raise DecodeError(f"image has size {m.width}x{m.height}")
    step = m.step or row
    if step < row:
        raise DecodeError(f"{m.encoding} image row step {step} < width·channels·bytes {row}")
    if len(m.data) < step * (m.height - 1) + row:
        raise DecodeError(
            f"{m.encoding} {m.width}x{m.height} image needs {step * m.height} bytes, "
            f"has {len(m.data)}"
        )
    if len(m.data) > step * m.height:
        raise DecodeError(
            f"{m.encoding} {m.width}x{m.height} image with row step {step} has {len(m.data)} "
            f"bytes, more than step·height = {step * m.height}: its encoding, size or step "
            "does not describe its data"
        )
    buf = np.frombuffer(m.data, dtype=np.uint8, count=min(len(m.data), step * m.height))
    if len(buf) < step * m.height:  # last row without padding
        buf = np.concatenate([buf, np.zeros(step * m.height - len(buf), np.uint8)])
    rows = buf.reshape(m.height, step)[:, :row]
    dt = np.dtype(dtype).newbyteorder(">" if m.is_bigendian else "<")
    return rows.view(dt).reshape(m.height, m.width, channels)


def color_array(m: ImageMsg | CompressedMsg) -> np.ndarray:
    """[H, W, 3] uint8 RGB (a fresh array) from an image or compressed-image record."""
    if isinstance(m, CompressedMsg):
        return decode_compressed(m.data, m.format)
    spec = _COLOR.get(m.encoding)
    if spec is None:
        raise UnsupportedEncodingError(
            f"colour image encoding {m.encoding!r} is not supported "
            f"(supported: {', '.join(sorted(COLOR_ENCODINGS))})"
        )
    ch, dt, order = spec
    px = _plane(m, ch, dt)
    if dt == "u2":
        px = (px >> 8).astype(np.uint8)
    if order == "mono":
        return np.repeat(px, 3, axis=2)
    px = px[..., :3]
    if order == "bgr":
        px = px[..., ::-1]
    return np.array(px, dtype=np.uint8)  # always a fresh, contiguous copy


def depth_array(m: ImageMsg) -> np.ndarray:
    """[H, W] float32 metres (a fresh array); 0 / NaN = invalid."""
    spec = _DEPTH.get(m.encoding) if isinstance(m, ImageMsg) else None
    if spec is None:
        enc = m.encoding if isinstance(m, ImageMsg) else f"compressed {m.format!r}"
        raise UnsupportedEncodingError(
            f"depth encoding {enc!r} is not supported (supported: {', '.join(sorted(_DEPTH))})"
        )
    dt, scale = spec
    px = _plane(m, 1, dt)[..., 0]
    if scale == 1.0:
        return px.astype(np.float32)  # astype always copies
    return (px.astype(np.float32) * np.float32(scale)).astype(np.float32)


_COMPRESSED_FORMATS = ("PNG", "JPEG", "WEBP")


_ORIENTATIONS = {
    2: "mirrored left-right",
    3: "rotated 180°",
    4: "mirrored top-bottom",
    5: "transposed",
    6: "to be turned 90° clockwise",
    7: "transversed",
    8: "to be turned 90° counter-clockwise",
}


def exif_orientation_problem(im: object) -> str | None:
    """Why an image with an EXIF orientation other than 1 (upright) is refused, else None.

    memix streams hold pixels as stored: the intrinsics, the depth image and the poses all
    refer to the stored pixel grid, so rotating the colour image alone to honour the tag would
    break them, and ignoring it would silently feed a viewer-rotated scene in another
    orientation. Such an image is refused with this reason."""
    try:
        value = int(im.getexif().get(0x0112, 1) or 1)  # type: ignore[attr-defined]
    except Exception:  # an unreadable EXIF block carries no usable orientation
        return None
    if value == 1 or value not in _ORIENTATIONS:
        return None
    return (
        f"the image has EXIF orientation {value} (stored {_ORIENTATIONS[value]} for display); "
        "memix streams carry pixels upright as stored, with intrinsics and depth on that grid, "
        "so rotated images are refused: re-encode them upright without the tag (e.g. "
        "PIL.ImageOps.exif_transpose) and transform their intrinsics and depth the same way"
    )


def decode_compressed(data: bytes | memoryview, fmt: str = "") -> np.ndarray:
    """Decode PNG/JPEG/WebP bytes to [H, W, 3] uint8 RGB.

    Raises:
        DecodeError: not a readable PNG, JPEG or WebP image.
        UnsupportedEncodingError: an EXIF orientation other than 1 (see
            :func:`exif_orientation_problem`).
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(bytes(data)), formats=_COMPRESSED_FORMATS) as im:
            problem = exif_orientation_problem(im)
            if problem is not None:
                raise UnsupportedEncodingError(problem)
            im.load()
            if im.mode in ("I;16", "I;16B", "I"):
                arr = np.asarray(im, dtype=np.uint32) >> 8
                return np.repeat(arr.astype(np.uint8)[..., None], 3, axis=2)
            if im.mode != "RGB":
                im = im.convert("RGB")
            return np.array(im, dtype=np.uint8)  # one fresh copy
    except UnsupportedEncodingError:
        raise
    except UnidentifiedImageError:
        raise DecodeError(
            f"cannot decode {fmt or 'compressed'} image bytes: not a PNG, JPEG or WebP image "
            f"({len(data)} bytes starting {bytes(data[:8])!r})"
        ) from None
    except Exception as exc:  # Pillow's plugins raise assorted types on corrupt input
        raise DecodeError(f"cannot decode {fmt or 'compressed'} image bytes ({exc})") from None


def image_format(data: bytes) -> str:
    """``"png"``, ``"jpeg"`` or ``"webp"`` from the magic bytes; raises ValueError otherwise."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    raise ValueError(f"image bytes start {data[:8]!r}: not PNG, JPEG or WebP")
