"""Progress bars for long work: one library (tqdm), one look, one switch.

Every command a user waits on (``memix run``, ``eval``, ``bench``, ``demo``, ``stream convert``,
``check``) shows its bars through :func:`progress_bar`: on stderr, only when stderr is a
terminal, and never under ``--no-progress`` (``enabled=False``). Rates use :func:`rate_text`,
which switches to seconds per frame below 0.05 frames per second instead of printing
``fps=0.0``.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

__all__ = ["progress_bar", "rate_text", "shown"]


def shown(enabled: bool = True, stream: TextIO | None = None) -> bool:
    """True when a bar would be drawn: ``enabled`` and ``stream`` (stderr) is a terminal."""
    out = sys.stderr if stream is None else stream
    isatty = getattr(out, "isatty", None)
    return bool(enabled and callable(isatty) and isatty())


def progress_bar(
    total: int | None = None,
    *,
    desc: str,
    unit: str = "frame",
    enabled: bool = True,
    initial: int = 0,
    leave: bool = True,
    position: int | None = None,
) -> Any:
    """A ``tqdm`` bar on stderr (ETA from ``total``); a disabled one (every method a no-op)
    unless :func:`shown`."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit=unit,
        leave=leave,
        position=position,
        dynamic_ncols=True,
        file=sys.stderr,
        disable=not shown(enabled),
    )


def rate_text(frames: int, seconds: float) -> str:
    """``"12.3 fps"``, or ``"187 s/frame"`` below 0.05 fps (where one decimal reads 0.0)."""
    if frames <= 0 or seconds <= 0:
        return "– fps"
    fps = frames / seconds
    if fps >= 0.05:
        return f"{fps:.1f} fps"
    return f"{seconds / frames:.0f} s/frame"
