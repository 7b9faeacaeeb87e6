"""Which camera a stream's ground-truth depth belongs to, per its ``memix.dataset`` metadata.

The frames' intrinsics describe the colour image. Depth is scored against the colour image's
prediction, so it must be registered to that camera; recon back-projects it, so it needs the
K of the depth image itself:

* ``depth_registered: false`` (7-Scenes raw ``depth.png``: another camera, another
  viewpoint): the depth cannot be scored; video depth and recon are skipped with that reason.
* ``depth_intrinsics`` (row-major 3×3, the depth camera's K at the depth resolution, e.g.
  ScanNet's depth camera) and depth stored at another size than the colour image: recon uses
  that K.
* depth at another size without ``depth_intrinsics``: registered depth resampled to another
  resolution, so the colour K is rescaled to the depth size (pixel centres at integers).
"""

from __future__ import annotations

import os

import numpy as np

UNREGISTERED = (
    "the stream's depth is not registered to the colour image (metadata depth_registered: "
    "false, e.g. raw 7-Scenes depth.png); convert with depth in the colour camera "
    "(7-Scenes depth.proj.png) to score depth"
)


def stream_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The ``memix.dataset`` metadata record of a stream ({} when it has none)."""
    import memix_stream

    with memix_stream.open(path) as stream:
        return dict(stream.metadata or {})


def depth_intrinsics(
    metadata: dict[str, str],
    colour_k: np.ndarray | None,
    image_hw: tuple[int, int],
    depth_hw: tuple[int, int],
    frames: int,
) -> np.ndarray | None:
    """K [T, 3, 3] (T = ``frames``) of the GT depth images, from the frames' colour K
    [T, 3, 3] (or None).

    Returns ``colour_k`` unchanged when depth and image share a size and the metadata names
    no depth camera.
    """
    if depth_hw == image_hw:
        return colour_k
    text = metadata.get("depth_intrinsics")
    if text:
        kd = np.array([float(v) for v in text.split()], dtype=np.float64).reshape(3, 3)
        return np.repeat(kd[None], frames, axis=0)
    if colour_k is None:
        return None
    from memix_stream.convert.calibration import rescale_intrinsics

    src = (image_hw[1], image_hw[0])
    dst = (depth_hw[1], depth_hw[0])
    return np.stack([rescale_intrinsics(k, src, dst) for k in colour_k])


def depth_unusable(metadata: dict[str, str]) -> str | None:
    """Why the stream's GT depth cannot be scored against colour predictions, or None."""
    return UNREGISTERED if metadata.get("depth_registered") == "false" else None
