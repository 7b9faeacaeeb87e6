"""Intrinsics from calibration messages: the pinhole K of a ``CameraInfo``-like message, and
the bytes after a CDR message's header (consecutive per-frame calibrations that differ only in
their header are decoded once by the reader)."""

from __future__ import annotations

import numpy as np

from memix_stream.errors import DecodeError

__all__ = ["cdr_body_after_header", "pinhole_matrix"]


def pinhole_matrix(k: np.ndarray) -> np.ndarray | None:
    """K [3, 3] of a calibration's row-major ``k``; None if uncalibrated (``fx = 0``, as an
    all-zero ROS ``CameraInfo.k``). A K that is not finite, has ``fx`` or ``fy`` ≤ 0, or whose
    last row is not ``0 0 1`` (a column-major K, say) is a :class:`DecodeError`: returned, it
    would be wrong intrinsics."""
    kk = np.asarray(k, dtype=np.float64).reshape(3, 3)
    if kk[0, 0] == 0:
        return None
    last_row = np.abs(kk[2] - (0.0, 0.0, 1.0)).max() <= 1e-6  # float32-written K round-off
    pinhole = kk[0, 0] > 0 and kk[1, 1] > 0 and bool(last_row)
    if not (np.isfinite(kk).all() and pinhole):
        raise DecodeError(
            f"calibration K {kk.ravel().tolist()} is not a pinhole matrix (finite, row-major "
            "[fx, s, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0; all zeros = uncalibrated)"
        )
    return kk


def cdr_body_after_header(data: bytes | memoryview) -> bytes | None:
    """The bytes of a CDR message after its ``std_msgs/Header`` (None if not CDR-shaped)."""
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        return None
    n = int.from_bytes(data[12:16], "little" if data[1] == 1 else "big")
    end = 16 + n
    return bytes(data[end:]) if end <= len(data) else None
