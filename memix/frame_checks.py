"""The smallest frame a backbone takes, checked the same way by every streamer.

A frame smaller than one image patch has no content for a patch embedding: a streamer would
only upsample it and "reconstruct" the interpolation. Each backbone's streamer therefore refuses
a frame below its documented minimum (CUT3R: 16×16 pixels; the toy model: its ``patch``;
LatentMem: its ``patch_size``) with :class:`~memix.errors.FrameSizeError`, and the tools that
step a stream (``memix run``, ``memix eval``, the environments) add the frame's index.
"""

from __future__ import annotations

from memix.errors import FrameSizeError


def check_frame_size(
    height: int, width: int, min_height: int, min_width: int, backbone: str
) -> None:
    """Raise :class:`FrameSizeError` if a ``height`` × ``width`` frame is below
    ``min_height`` × ``min_width`` pixels; the message names both sizes and the backbone."""
    h, w = int(height), int(width)
    if h < min_height or w < min_width:
        raise FrameSizeError(
            f"a {w}x{h} (WxH) frame is too small for backbone {backbone!r}: it needs at least "
            f"{min_width}x{min_height} pixels (one image patch); a smaller frame would only be "
            "upsampled, not reconstructed"
        )


def at_frame(exc: FrameSizeError, index: int | None) -> FrameSizeError:
    """``exc`` with ``frame <index>: `` in front (unchanged when the index is unknown)."""
    if index is None:
        return exc
    return FrameSizeError(f"frame {index}: {exc}")
