"""Binary little-endian PLY point clouds (x, y, z float32 and red, green, blue uint8).

The files open in MeshLab, CloudCompare, Blender and Foxglove's 3D panel (via import).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from memix.atomic import atomic_write

__all__ = ["read_ply", "subsample_points", "write_ply"]

_VERTEX = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)


def write_ply(
    path: str | os.PathLike[str], points: np.ndarray, colors: np.ndarray | None = None
) -> None:
    """Write ``[N, 3]`` points (and ``[N, 3]`` uint8 RGB colours, default grey) atomically."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"write_ply: points must be [N, 3]; got {pts.shape}")
    if colors is None:
        cols = np.full(pts.shape, 200, dtype=np.uint8)
    else:
        cols = np.asarray(colors)
        if cols.shape != pts.shape:
            raise ValueError(f"write_ply: colors {cols.shape} must match points {pts.shape}")
        cols = cols.astype(np.uint8)
    data = np.empty(pts.shape[0], dtype=_VERTEX)
    for i, name in enumerate("xyz"):
        data[name] = pts[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        data[name] = cols[:, i]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by memix\n"
        f"element vertex {pts.shape[0]}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())


def read_ply(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a :func:`write_ply` file: ``(points [N, 3] float32, colors [N, 3] uint8)``."""
    raw = Path(path).read_bytes()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file (missing 'ply' magic or 'end_header')")
    header = raw[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: only binary_little_endian PLY is supported")
    count = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    data = np.frombuffer(raw, dtype=_VERTEX, count=count, offset=end + len(b"end_header\n"))
    pts = np.stack([data["x"], data["y"], data["z"]], axis=1)
    cols = np.stack([data["red"], data["green"], data["blue"]], axis=1)
    return pts, cols


def subsample_points(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` points, sorted, deterministic for ``seed``."""
    if n <= max_points:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False))
