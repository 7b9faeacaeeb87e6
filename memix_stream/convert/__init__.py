"""Dataset converters to the memix stream profile: ``convert(dataset, src, out, **options)``."""

from __future__ import annotations

import importlib
import os

from memix_stream.convert.common import ConvertError

DATASETS = {
    "tum": "memix_stream.convert.tum",
    "7scenes": "memix_stream.convert.sevenscenes",
    "kitti": "memix_stream.convert.kitti",
    "scannet": "memix_stream.convert.scannet",
    "images": "memix_stream.convert.images",
}


def convert(dataset: str, src: str | os.PathLike, out: str | os.PathLike, **options: object) -> int:
    """Convert ``src`` (a ``dataset`` directory) to the MCAP file ``out``; returns the frame count.

    Options (each converter takes those it uses): ``fps``, ``intrinsics`` (``"fx,fy,cx,cy"``),
    ``sequence`` / ``subset`` (which drive / eval subset), ``depth`` (KITTI depth dir).
    """
    mod = DATASETS.get(dataset)
    if mod is None:
        raise ConvertError(f"unknown dataset {dataset!r} (known: {', '.join(DATASETS)})")
    return importlib.import_module(mod).convert(src, out, **options)


__all__ = ["DATASETS", "ConvertError", "convert"]
