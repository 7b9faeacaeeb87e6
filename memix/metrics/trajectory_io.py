"""TUM-format trajectory files.

Format: one pose per line, ``timestamp tx ty tz qx qy qz qw`` (camera-to-world, Hamilton unit
quaternion, scalar last, as the TUM RGB-D benchmark and ``evo_traj tum`` use); lines starting
with ``#`` and blank lines are ignored. Poses in memory are ``[N, 4, 4]`` float64 camera-to-world.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

from memix.atomic import atomic_write
from memix.errors import InputError

__all__ = ["poses_from_tum_rows", "read_tum", "tum_rows", "write_tum"]


def tum_rows(poses: np.ndarray, timestamps: np.ndarray | None = None) -> np.ndarray:
    """[N, 8] rows ``t x y z qx qy qz qw`` for [N, 4, 4] camera-to-world poses (qw ≥ 0)."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (4, 4):
        raise ValueError(f"tum_rows: poses must be [N, 4, 4]; got {p.shape}")
    n = p.shape[0]
    ts = (
        np.arange(n, dtype=np.float64) if timestamps is None else np.asarray(timestamps, np.float64)
    )
    if ts.shape != (n,):
        raise ValueError(f"tum_rows: {ts.shape[0] if ts.ndim else 0} timestamps for {n} poses")
    q = Rotation.from_matrix(p[:, :3, :3]).as_quat()  # x y z w
    q[q[:, 3] < 0] *= -1.0
    return np.concatenate([ts[:, None], p[:, :3, 3], q], axis=1)


def poses_from_tum_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`tum_rows`: ``(timestamps [N], poses [N, 4, 4])``."""
    r = np.asarray(rows, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 8:
        raise ValueError(f"TUM rows must be [N, 8] (t x y z qx qy qz qw); got {r.shape}")
    poses = np.tile(np.eye(4), (r.shape[0], 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(r[:, 4:8]).as_matrix()
    poses[:, :3, 3] = r[:, 1:4]
    return r[:, 0].copy(), poses


def write_tum(
    path: str | os.PathLike[str], poses: np.ndarray, timestamps: np.ndarray | None = None
) -> None:
    """Write a TUM trajectory atomically (temp file in the same folder + ``os.replace``)."""
    rows = tum_rows(poses, timestamps)
    with atomic_write(path) as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for row in rows:
            f.write(" ".join(repr(float(v)) for v in row) + "\n")


QUAT_NORM_TOL = 1e-2
"""Largest |‖q‖ − 1| :func:`read_tum` accepts: a quaternion rounded to d decimals is off by up
to 10^-d in norm (TUM's own files use 4; tools writing 2 or 3 exist), and evo reads such files
too. The quaternion is normalised when converted to a rotation."""


def read_tum(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory: ``(timestamps [N], camera-to-world poses [N, 4, 4])``.

    Lines are ``timestamp tx ty tz qx qy qz qw`` (spaces or commas; ``#`` comments and blank
    lines skipped). Raises :class:`~memix.errors.InputError` (a ``ValueError``) naming the file
    and line for a wrong field count, a non-number, a non-finite value or a quaternion whose
    norm is not 1 within :data:`QUAT_NORM_TOL`, and for a file without poses.
    """
    rows = []
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 8:
                raise InputError(
                    f"{path}:{lineno}: expected 8 values 'timestamp tx ty tz qx qy qz qw', "
                    f"got {len(parts)}"
                )
            try:
                row = [float(v) for v in parts]
            except ValueError:
                raise InputError(
                    f"{path}:{lineno}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', "
                    f"got {s!r}"
                ) from None
            if not np.isfinite(row).all():
                raise InputError(f"{path}:{lineno}: non-finite value in {s!r}")
            norm = float(np.linalg.norm(row[4:8]))
            if abs(norm - 1.0) > QUAT_NORM_TOL:
                raise InputError(
                    f"{path}:{lineno}: the quaternion qx qy qz qw has norm {norm:.6g}; a "
                    f"rotation needs a unit quaternion (within {QUAT_NORM_TOL:g})"
                )
            rows.append(row)
    if not rows:
        raise InputError(f"{path}: no poses")
    return poses_from_tum_rows(np.array(rows))
