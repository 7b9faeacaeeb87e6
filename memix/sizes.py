"""One spelling of image sizes on the command line: ``WIDTHxHEIGHT`` in pixels (``64x48``).

``memix bench --size`` and ``memix check --size`` both read it with :func:`parse_wxh`, as
``memix stream synth`` takes ``--width`` / ``--height``. Arrays stay [H, W, 3].
"""

from __future__ import annotations

import re

from memix.errors import InputError

__all__ = ["parse_wxh"]

_WXH = re.compile(r"\s*(\d+)\s*[x×]\s*(\d+)\s*", re.IGNORECASE)


def parse_wxh(text: str, flag: str = "--size") -> tuple[int, int]:
    """``"64x48"`` (or ``64×48``) → ``(width, height)`` = (64, 48).

    Raises:
        InputError: not two positive integers joined by ``x``; the message names ``flag`` and
            says the width comes first.
    """
    m = _WXH.fullmatch(text)
    w, h = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    if w < 1 or h < 1:
        raise InputError(
            f"{flag} {text!r}: expected WIDTHxHEIGHT in pixels, width first, e.g. 64x48"
        )
    return w, h
