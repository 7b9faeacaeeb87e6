"""Dataset converters to the memix stream profile.

``convert(dataset, src, out, **options)`` returns the frame count and issues each warning as a
:class:`ConvertWarning`; ``convert_dataset`` returns the :class:`ConvertLog` (warnings, and per
written stream how many frames have an image, depth, pose and intrinsics) instead.
"""

from __future__ import annotations

import importlib
import os
import warnings

from memix_stream.convert.common import ConvertError
from memix_stream.convert.report import ConvertLog

DATASETS = {
    "tum": "memix_stream.convert.tum",
    "7scenes": "memix_stream.convert.sevenscenes",
    "kitti": "memix_stream.convert.kitti",
    "scannet": "memix_stream.convert.scannet",
    "images": "memix_stream.convert.images",
}


class ConvertWarning(UserWarning):
    """Something an evaluation may need is missing from the converted stream."""


def convert_dataset(
    dataset: str,
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    strict: bool = False,
    **options: object,
) -> ConvertLog:
    """Convert ``src`` (a ``dataset`` directory) to ``out``; returns what was written.

    ``out`` is an ``.mcap`` file, or a directory for layouts holding several sequences (a
    7-Scenes scene folder: one ``seq-XX.mcap`` each). Options (each converter takes those it
    uses): ``fps``, ``intrinsics`` (``"fx,fy,cx,cy"``), ``sequence`` (drive / odometry sequence
    / 7-Scenes sequences), ``subset`` (ScanNet eval subset), ``depth`` (KITTI depth dir),
    ``camera`` (KITTI ``image_02`` or ``image_03``), ``split`` (7-Scenes ``train``/``test``).
    ``strict`` makes every warning a ConvertError (nothing is written then).
    """
    mod = DATASETS.get(dataset)
    if mod is None:
        raise ConvertError(f"unknown dataset {dataset!r} (known: {', '.join(DATASETS)})")
    log = ConvertLog(strict=strict)
    importlib.import_module(mod).convert(src, out, log=log, **options)
    return log


def convert(dataset: str, src: str | os.PathLike, out: str | os.PathLike, **options: object) -> int:
    """Like :func:`convert_dataset`, but returns the number of frames written and issues each
    warning through :mod:`warnings` as a :class:`ConvertWarning`."""
    log = convert_dataset(dataset, src, out, **options)
    for message in log.warnings:
        warnings.warn(message, ConvertWarning, stacklevel=2)
    return log.frames


__all__ = ["DATASETS", "ConvertError", "ConvertLog", "ConvertWarning", "convert", "convert_dataset"]
