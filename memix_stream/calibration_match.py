"""Which calibration message belongs to a frame: matched by header stamp, not by arrival.

Recorders log a message when it arrives, so a camera's ``CameraInfo`` often lands just after
the image it describes (same header stamp, later log time). Matching by log time alone gives
such a frame the previous calibration: one frame late whenever the intrinsics change. The
reader therefore takes, for each frame, the calibration with the latest header stamp at or
before the image's header stamp, among the calibration messages logged before the next image
(and a few before the frame's own log-time match, for stamps that run ahead of arrival).
Frames or calibrations without a stamp (0) keep the log-time match: the latest calibration
logged at or before the frame, the first one for frames before it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

LOOKBACK = 8
"""Calibrations before the frame's log-time match that are still considered by stamp."""


def window_ends(calib_log_t: np.ndarray, next_image_log_t: np.ndarray) -> np.ndarray:
    """Per frame, the last calibration index logged before the next image (−1 if none).

    ``next_image_log_t``: the log time of the image message after each frame's (int64 max for
    the last one)."""
    return np.searchsorted(calib_log_t, next_image_log_t, side="left") - 1


def by_stamp(
    log_match: int, window_end: int, image_stamp: int, stamp_of: Callable[[int], int]
) -> int:
    """The calibration index for one frame (see the module doc).

    Args:
        log_match: the log-time match (latest calibration logged at or before the frame).
        window_end: :func:`window_ends` for the frame.
        image_stamp: the image's header stamp, ns (0: unstamped).
        stamp_of: header stamp of calibration ``j``, ns (0: unstamped).
    """
    if image_stamp <= 0:
        return log_match
    for j in range(max(window_end, log_match), max(log_match - LOOKBACK, 0) - 1, -1):
        stamp = stamp_of(j)
        if 0 < stamp <= image_stamp:
            return j
    return log_match
