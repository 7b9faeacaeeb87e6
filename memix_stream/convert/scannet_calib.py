"""ScanNet calibration: the sensor sizes an export's K was made for, and fitting K to the
stored images (exports may resize colour and depth without rescaling K).

Where the calibration's own image size comes from, first found wins:

* ``_info.txt`` (C++ SensReader output, and written beside some exports):
  ``m_colorWidth = 1296``, ``m_colorHeight``, ``m_depthWidth``, ``m_depthHeight``,
  ``m_calibrationColorIntrinsic = <16 numbers>``, ``m_calibrationDepthIntrinsic``,
  ``m_depthShift``;
* ``<scene>.txt`` of the ScanNet scan folder: ``colorWidth = 1296``, ``colorHeight``,
  ``depthWidth``, ``depthHeight``;
* else the ScanNet sensor sizes (colour 1296×968, depth 640×480) when K's principal point
  fits one of them (within 1 %).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from memix_stream.convert.calibration import check_intrinsics, implied_size, rescale_intrinsics
from memix_stream.convert.common import ConvertError, text_lines

SENSOR_SIZES = {"color": (1296, 968), "depth": (640, 480)}
"""ScanNet's iPad colour camera and Structure depth sensor image sizes (pixels)."""


def read_info(path: Path) -> dict[str, str]:
    """``key = value`` lines of ``_info.txt`` / ``<scene>.txt`` (other lines are ignored)."""
    out = {}
    for line in text_lines(path):
        key, sep, value = line.partition("=")
        if sep:
            out[key.strip()] = value.strip()
    return out


def info_matrix(path: Path, info: dict[str, str], key: str) -> np.ndarray | None:
    """The 3×3 K of a 16-number ``key`` entry (4×4 row-major), or None if absent."""
    if key not in info:
        return None
    try:
        v = np.array([float(x) for x in info[key].split()], dtype=np.float64)
    except ValueError:
        raise ConvertError(f"{path}: {key} is not numbers: {info[key]!r}") from None
    if v.size != 16:
        raise ConvertError(f"{path}: {key} has {v.size} numbers, expected 16 (a 4x4 matrix)")
    return v.reshape(4, 4)[:3, :3].copy()


def info_size(path: Path, info: dict[str, str], kind: str) -> tuple[int, int] | None:
    """``(width, height)`` of ``kind`` (``color`` / ``depth``) from either file's keys."""
    for wk, hk in ((f"m_{kind}Width", f"m_{kind}Height"), (f"{kind}Width", f"{kind}Height")):
        if wk in info and hk in info:
            try:
                return int(info[wk]), int(info[hk])
            except ValueError:
                raise ConvertError(f"{path}: {wk}/{hk} are not integers") from None
    return None


def fit_to_images(
    k: np.ndarray,
    stored: tuple[int, int],
    calib_size: tuple[int, int] | None,
    kind: str,
    source: str,
) -> tuple[np.ndarray, str | None, list[str]]:
    """K for images of size ``stored`` = (w, h); returns ``(K, note, warnings)``.

    ``calib_size`` is the size K was made for if known (an info file). A K for another size
    is rescaled (``note`` says from what); a K that fits neither the stored images nor a known
    ScanNet sensor size is refused with both sizes named.
    """
    if calib_size is None:
        implied = implied_size(k)
        sensor = SENSOR_SIZES[kind]
        near = all(abs(a - b) <= 0.01 * b for a, b in zip(implied, sensor))
        fits = all(abs(a - b) <= 0.05 * b for a, b in zip(implied, stored))
        if near and stored != sensor and not fits:
            calib_size = sensor
            origin = f"ScanNet's {kind} sensor size, which K's principal point fits"
        elif not fits:
            w0, h0 = implied
            raise ConvertError(
                f"{source}: K's principal point ({k[0, 2]:g}, {k[1, 2]:g}) is that of a "
                f"{w0}x{h0} image, but the {kind} images are {stored[0]}x{stored[1]}; give "
                "K for these images with --intrinsics (or add the export's _info.txt)"
            )
    else:
        origin = "the info file"
    if calib_size is not None and calib_size != stored:
        k = rescale_intrinsics(k, calib_size, stored)
        note = (
            f"{kind} K rescaled from {calib_size[0]}x{calib_size[1]} ({origin}) to the stored "
            f"{stored[0]}x{stored[1]} images"
        )
    else:
        note = None
    return k, note, check_intrinsics(k, stored[0], stored[1], source)
