"""Format-neutral records for the four message kinds memix_stream understands.

The ROS 2 (CDR) and Foxglove (protobuf/JSON) codecs both decode into these, so the reader
never looks at a wire format. Timestamps are integer nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IMAGE, COMPRESSED, CALIBRATION, TRANSFORM = "image", "compressed", "calibration", "transform"
"""Message kinds (what a schema carries)."""


@dataclass
class ImageMsg:
    """An uncompressed image (``sensor_msgs/Image`` / ``foxglove.RawImage``)."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: bytes | memoryview


@dataclass
class CompressedMsg:
    """An encoded image (``sensor_msgs/CompressedImage`` / ``foxglove.CompressedImage``)."""

    stamp_ns: int
    frame_id: str
    format: str
    data: bytes | memoryview


@dataclass
class CalibrationMsg:
    """Pinhole calibration (``sensor_msgs/CameraInfo`` / ``foxglove.CameraCalibration``).

    ``k`` is the row-major 3×3 intrinsic matrix (9 float64), ``p`` the 3×4 projection (12).
    """

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    distortion_model: str
    d: np.ndarray
    k: np.ndarray
    r: np.ndarray
    p: np.ndarray


@dataclass
class TransformMsg:
    """One rigid transform ``parent ← child``: maps child-frame points into the parent frame.

    For a camera pose (child = camera optical frame, parent = world) this is camera-to-world.
    ``translation`` is (x, y, z) metres, ``rotation`` the unit quaternion (x, y, z, w).
    """

    stamp_ns: int
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


def quat_to_matrix(q: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """Rotation matrix [3, 3] float64 of quaternion ``q = (x, y, z, w)`` (normalised first).

    This closed form stays in the core on purpose: every stream read (``memix run``) needs it and
    scipy is an optional extra. It agrees with ``scipy.spatial.transform.Rotation.from_quat`` to
    ~1e-16 (tests/memix_stream/test_rotations.py checks it).
    """
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {(x, y, z, w)} has no orientation (norm² {n})")
    s = 2.0 / n
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w ≥ 0, of the rotation nearest to ``r`` [3, 3].

    Computed by ``scipy.spatial.transform.Rotation.from_matrix`` (which maps a slightly
    non-orthonormal matrix from a text file to its nearest rotation) in canonical form. Needs
    scipy (``pip install 'memix[convert]'``); without it raises :class:`ImportError` saying so.
    """
    try:
        from scipy.spatial.transform import Rotation
    except ImportError:
        raise ImportError(
            "writing a camera pose as a quaternion needs scipy (not installed): "
            "pip install 'memix[convert]'"
        ) from None
    m = np.asarray(r, dtype=np.float64)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        raise ValueError(f"rotation must be a finite [3, 3] matrix, got shape {m.shape}")
    return Rotation.from_matrix(m).as_quat(canonical=True)


def pose_matrix(translation: tuple[float, ...], rotation: tuple[float, ...]) -> np.ndarray:
    """4×4 float64 rigid transform from translation (x, y, z) and quaternion (x, y, z, w)."""
    if len(translation) != 3 or not all(np.isfinite(float(v)) for v in translation):
        shown = tuple(float(v) for v in translation)
        raise ValueError(f"translation {shown} is not three finite numbers")
    t = np.eye(4, dtype=np.float64)
    t[:3, :3] = quat_to_matrix(rotation)
    t[:3, 3] = translation
    return t
