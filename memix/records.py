"""What an :class:`~memix.session.UpdateSession` reports: per-frame records and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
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

    def add_frame(self, rec: StepRecord, written: Tensor, keep: bool = False) -> None:
        """Count one committed frame. ``written`` is a bool mask [B, S] or a gate [B, S]
        (a token counts as written where it is ≠ 0); ``keep`` also stores the frame's mask
        and gate (``rec``) on the CPU."""
        if (
            written.device.type == "cpu"
            and self.write_counts.device.type == "cpu"
            and type(written) is torch.Tensor
            and written.dtype in (torch.bool, torch.float32, torch.float64)
            and not written.requires_grad
        ):
            # NumPy on [B, S]-sized arrays: microseconds, where torch's ne/sum/add kernels
            # cost tens of microseconds each when cold after the decoder
            w = written.numpy()
            hit = w if w.dtype == np.bool_ else w != 0
            per_token = hit[0] if hit.shape[0] == 1 else np.count_nonzero(hit, axis=0)
            self.write_counts = torch.from_numpy(self.write_counts.numpy() + per_token)
        else:
            if written.dtype != torch.bool:
                written = written != 0
            counts = written.sum(dim=0).to(torch.long)
            if self.write_counts.device != counts.device:
                self.write_counts = self.write_counts.to(counts.device)
            self.write_counts = self.write_counts + counts
        self.frames += 1
        if keep:
            self.masks.append(rec.mask.detach().cpu().clone())
            self.gates.append(rec.gate.detach().to(torch.float32).cpu().clone())
