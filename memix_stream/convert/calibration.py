"""Checking that a calibration fits the images it is stored with, and rescaling it.

Pixel convention (docs/stream-format.md): integer ``(u, v)`` is a pixel centre, so an image
``w`` pixels wide spans ``u ∈ [-0.5, w - 0.5]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

FOV_RANGE_DEG = (5.0, 170.0)
"""Horizontal and vertical fields of view outside this range make a focal length implausible."""


def rescale_intrinsics(
    k: np.ndarray, src_wh: tuple[int, int], dst_wh: tuple[int, int]
) -> np.ndarray:
    """K of an image of size ``src_wh`` resized (whole, not cropped) to ``dst_wh``.

    With pixel centres at integers, ``u' = (u + 0.5) · s - 0.5`` for ``s = w' / w``, so
    ``fx' = fx · sx`` and ``cx' = (cx + 0.5) · sx - 0.5`` (likewise y). Returns a new [3, 3].
    """
    sx = dst_wh[0] / src_wh[0]
    sy = dst_wh[1] / src_wh[1]
    out = np.array(k, dtype=np.float64, copy=True)
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[1, 1] *= sy
    out[0, 2] = (out[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (out[1, 2] + 0.5) * sy - 0.5
    return out


def implied_size(k: np.ndarray) -> tuple[int, int]:
    """The image size whose centre is K's principal point: ``(round(2cx + 1), round(2cy + 1))``."""
    return round(2 * float(k[0, 2]) + 1), round(2 * float(k[1, 2]) + 1)


def check_intrinsics(k: np.ndarray, width: int, height: int, source: str) -> list[str]:
    """Check K [3, 3] (pixels) against a ``width`` × ``height`` image; returns warnings.

    A principal point outside the image (K made for another image size: the images were
    resized or cropped), a field of view outside ``FOV_RANGE_DEG`` or pixels far from square
    (``fx / fy`` outside [0.5, 2]) each give one warning naming ``source`` (where K came
    from); K is kept as given either way (the caller says so, or refuses).
    """
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    out = []
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        w0, h0 = implied_size(k)
        out.append(
            f"{source}: principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} "
            f"images (it is the centre of a {w0}x{h0} image): K was made for another image "
            "size; kept as given, pass --intrinsics with K for these images"
        )
    lo, hi = FOV_RANGE_DEG
    for axis, f, n in (("horizontal", fx, width), ("vertical", fy, height)):
        fov = math.degrees(2 * math.atan(n / (2 * f)))
        if not lo <= fov <= hi:
            out.append(
                f"{source}: focal length {f:g} px gives a {axis} field of view of {fov:.1f}° on "
                f"the {width}x{height} images (plausible: {lo:g}-{hi:g}°); kept as given"
            )
    if not 0.5 <= fx / fy <= 2.0:
        out.append(f"{source}: fx / fy = {fx / fy:.3g} (pixels far from square); kept as given")
    return out


def describe(k: np.ndarray) -> str:
    """``"fx fy cx cy"`` with %g numbers, for metadata and summaries."""
    return " ".join(f"{v:g}" for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2]))


class FitChecker:
    """Runs :func:`check_intrinsics` once per distinct (K, image size) of a conversion and
    passes its warnings to ``warn``; the ``checked`` set says which sizes were checked."""

    def __init__(self, warn: Callable[[str], None]):
        self._warn = warn
        self._seen: set[tuple[bytes, int, int]] = set()
        self.checked: set[tuple[int, int]] = set()
        self.failed = 0

    def __call__(self, k: np.ndarray, width: int, height: int, source: str) -> None:
        key = (np.asarray(k, np.float64).tobytes(), width, height)
        if key in self._seen:
            return
        self._seen.add(key)
        self.checked.add((width, height))
        for message in check_intrinsics(k, width, height, source):
            self.failed += 1
            self._warn(message)

    def note(self) -> str:
        """Summary remark: the image sizes every K was checked against, and the outcome."""
        sizes = ", ".join(f"{w}x{h}" for w, h in sorted(self.checked))
        if not sizes:
            return ""
        verdict = f"{self.failed} warning(s)" if self.failed else "fits (principal point inside)"
        return f"K checked against {sizes}: {verdict}"
