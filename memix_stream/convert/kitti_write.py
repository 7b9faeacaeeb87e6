"""Writing one KITTI stream from per-frame files (shared by the KITTI layouts)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from memix_stream.convert.calibration import FitChecker
from memix_stream.convert.common import ConvertError, image_bytes
from memix_stream.convert.kitti_files import read_depth
from memix_stream.convert.report import ConvertLog
from memix_stream.recorder import Recorder


def write_stream(
    out: Path,
    log: ConvertLog,
    meta: dict[str, str],
    times: list[int],
    images: list[Path],
    depths: list[Path | None],
    ks: list[np.ndarray | None],
    k_from: str | list[str],
    poses: list[np.ndarray] | None = None,
) -> None:
    """Write one KITTI stream: per frame its image file, depth file (or None), K (or None) and
    camera-to-world pose (``poses``: one [4, 4] per frame, or None for none). ``k_from`` names
    where K came from in errors (one name, or one per frame); ``meta["poses"]`` names the
    pose file."""
    fit = FitChecker(log.warn)
    with Recorder(out, metadata=meta) as rec:
        log.start(out)
        for i, (t, img, dpath, k) in enumerate(zip(times, images, depths, ks)):
            w, h = rec.add_image(t, image_bytes(img))
            if k is not None:
                fit(k, w, h, k_from if isinstance(k_from, str) else k_from[i])
                rec.add_intrinsics(t, k, w, h)
            if dpath is not None:
                rec.add_depth(t, read_depth(dpath))
            if poses is not None:
                try:
                    rec.add_pose(t, poses[i])
                except ValueError as exc:
                    raise ConvertError(f"{meta['poses']}: line {i + 1}: {exc}") from None
            log.frame(depth=dpath is not None, pose=poses is not None, intrinsics=k is not None)
        if fit.note():
            log.note(fit.note())
