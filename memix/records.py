"""What an :class:`~memix.session.UpdateSession` reports: per-frame records and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import Tensor

__all__ = ["Diagnostics", "StepRecord"]


@dataclass
class StepRecord:
    """What the session decided for one frame (or one layer, for ``per_layer``).

    Attributes:
        first_frame: whether the frame was a first frame.
        scores: [B, S] float32 token scores, or None when the selector needed none (or the mask
            came from the first-frame rule or an override).
        mask: BoolTensor [B, S], the selector's token mask M (for a ``per_layer`` frame record:
            True where any layer's mask was True).
        gate: [B, S], the write gate G = M ⊙ β actually blended (for a ``per_layer`` frame
            record: the last layer's).
        frame: 0-based frame index within the stream.
        layer: the layer of a per-layer record; None for a frame record.
        layer_calls: number of ``layer()`` calls the adapter made this frame.
        attention_calls: number of ``attention()`` calls the adapter made this frame.
        attention_shapes: ``(q.shape, k.shape)`` of each attention report this frame.
        layers: per-layer records (``per_layer`` writer only).
    """

    first_frame: bool
    scores: Tensor | None
    mask: Tensor
    gate: Tensor
    frame: int = 0
    layer: int | None = None
    layer_calls: int = 0
    attention_calls: int = 0
    attention_shapes: list[tuple[tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)
    layers: list[StepRecord] = field(default_factory=list)


@dataclass
class Diagnostics:
    """Accumulated over committed frames (not cleared by ``UpdateSession.reset``).

    Attributes:
        write_counts: LongTensor [S], frames in which each token was written (G ≠ 0; for
            ``per_layer``: G ≠ 0 in any layer), summed over the batch.
        frames: frames committed.
        masks: per-frame BoolTensor [B, S] masks on the CPU (only with ``record=True``).
        gates: per-frame [B, S] float32 gates G on the CPU (only with ``record=True``).
    """

    write_counts: Tensor
    frames: int = 0
    masks: list[Tensor] = field(default_factory=list)
    gates: list[Tensor] = field(default_factory=list)
