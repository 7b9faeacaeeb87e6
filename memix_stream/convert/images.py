"""A directory of images (PNG/JPEG, natural sort order), stored unchanged at ``fps``."""

from __future__ import annotations

import os

from memix_stream.convert.calibration import FitChecker
from memix_stream.convert.common import (
    ConvertError,
    frame_period_ns,
    image_bytes,
    natural_key,
    parse_intrinsics,
    require_dir,
)
from memix_stream.convert.report import ConvertLog
from memix_stream.recorder import Recorder

EXTENSIONS = (".png", ".jpg", ".jpeg")


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: float = 30.0,
    log: ConvertLog,
    intrinsics: str | None = None,
    **_: object,
) -> None:
    """Convert every image in ``src`` (one frame each, ``i · round(1e9 / fps)`` ns); frames
    carry ``intrinsics`` if given (checked against the image size), else none (a warning)."""
    root = require_dir(src)
    files = sorted(
        (p for p in root.iterdir() if p.suffix.lower() in EXTENSIONS and p.is_file()),
        key=lambda p: natural_key(p.name),
    )
    if not files:
        raise ConvertError(f"{root}: no {'/'.join(EXTENSIONS)} files")
    k = parse_intrinsics(intrinsics)
    period = frame_period_ns(fps)
    meta = {"source": "images", "sequence": root.name, "timestamps": f"frame_index * {period} ns"}
    if k is None:
        log.warn(
            f"{root}: a folder of images has no calibration (no intrinsics); pass --intrinsics"
        )
    first: tuple[int, int, str] | None = None
    fit = FitChecker(log.warn)
    with Recorder(out, metadata=meta) as rec:
        log.start(out)
        for i, p in enumerate(files):
            t = i * period
            try:
                w, h = rec.add_image(t, image_bytes(p))
            except ValueError as exc:
                raise ConvertError(f"{p}: {exc}") from None
            if first is None:
                first = (w, h, p.name)
            elif (w, h) != first[:2]:
                raise ConvertError(
                    f"{p}: is {w}x{h}, but {first[2]} (the first image) is {first[0]}x"
                    f"{first[1]}; a stream's frames share one size (resize or split the folder)"
                )
            if k is not None:
                fit(k, w, h, "--intrinsics")
                rec.add_intrinsics(t, k, w, h)
            log.frame(depth=False, pose=False, intrinsics=k is not None)
        if fit.note():
            log.note(fit.note())
