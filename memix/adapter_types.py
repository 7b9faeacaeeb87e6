"""The data types of the hook-file contract: what a backbone adapter hands the memix core.

:class:`StateSpec` (sizes of the token state), :class:`FrameTokens` (one frame's lazy token
sources), :class:`FramePrediction` (one frame's outputs in memix's units), and the
:class:`Removable` / :class:`StreamingBackbone` protocols. They sit below every other core
module (:mod:`memix.protocols`, :mod:`memix.context`, :mod:`memix.slots` and
:mod:`memix.adapter` import them, never the reverse); :mod:`memix.adapter` re-exports them,
which is where plugin authors import them from.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import torch

__all__ = ["FramePrediction", "FrameTokens", "Lazy", "Removable", "StateSpec", "StreamingBackbone"]

Lazy = Callable[[], "torch.Tensor"]
"""A zero-argument callable returning a tensor; evaluated only if a component needs it."""


@dataclass(frozen=True)
class StateSpec:
    """Static description of a backbone's recurrent token state.

    Attributes:
        num_tokens: S, number of state tokens (768 for the released CUT3R).
        dim: D, channels per state token.
        num_layers: L, number of state-decoder layers that rewrite the state each frame.
        grid: ``(rows, cols)`` if the state tokens lie on a 2D grid in row-major token order
            (CUT3R: ``(ceil(S / 28), 28)`` from its state positions; the last row may be
            partial); ``None`` if they have no 2D layout. Used by the ``grid`` partition.
        num_prefix_keys: number of non-image keys at the start of the image stream seen by
            the state-stream cross-attention (CUT3R: 1, the pose token).
    """

    num_tokens: int
    dim: int
    num_layers: int
    grid: tuple[int, int] | None = None
    num_prefix_keys: int = 0


@dataclass
class FrameTokens:
    """What the adapter exposes about one frame before the state decoder runs.

    Every tensor source is lazy, so nothing is computed unless a component needs it.

    Attributes:
        first_frame: True on the first frame of a stream and on the first frame after a
            reset (the frame whose pose query is the learned pose token in CUT3R).
        prev_state: S_{t−1}, [B, S, D], the state the decoder reads this frame.
        image_tokens: X_t, [B, N, D]: the image tokens projected to the decoder width
            (CUT3R: ``decoder_embed(encoder output)``, no pose token).
        decoded_tokens: Y_t, [B, N, D]: the decoded image-stream tokens after the final
            norm, without prefix tokens. Only valid once the decoder has run (read at commit).
        encoder_tokens: the raw encoder output, [B, N, E] (TTSA3R's observation change).
    """

    first_frame: bool
    prev_state: torch.Tensor
    image_tokens: Lazy
    decoded_tokens: Lazy
    encoder_tokens: Lazy


class Removable(Protocol):
    """A handle that undoes one installed seam."""

    def remove(self) -> None:
        """Restore exactly what was there before the seam was installed."""


@dataclass
class FramePrediction:
    """One frame's prediction, in the units and conventions every memix tool uses.

    Attributes:
        depth: [H, W] float32, metres up to the backbone's scale ambiguity; z of
            ``pts3d_self``.
        pts3d_self: [H, W, 3] float32, points in the frame's own camera coordinates
            (OpenCV: x right, y down, z forward).
        pts3d_world: [H, W, 3] float32, points in the world frame (the first frame's camera).
        conf: [H, W] float32 confidence, ≥ 1 for CUT3R's ``1 + exp`` head.
        camera_pose: [4, 4] float64, camera-to-world.
        rgb: [H, W, 3] uint8, the image as the backbone saw it (after preprocessing).
    """

    depth: Any
    pts3d_self: Any
    pts3d_world: Any
    conf: Any
    camera_pose: Any
    rgb: Any


class StreamingBackbone(Protocol):
    """A backbone that consumes frames one at a time with O(1) memory in stream length.

    It is the ``model`` piece of a snapshot (:mod:`memix.snapshots`, the
    :class:`~memix.snapshots.Snapshottable` pair): ``snapshot_state`` / ``restore_state``
    carry the backbone's recurrent stream state only. An attached policy's state (the update
    session, the hook file's seams) is the attachment's
    (:meth:`memix.attach.AttachHandle.snapshot_pieces`); the streamer never reads or resets
    the session."""

    def reset(self) -> None:
        """Forget the stream: the next frame is a first frame."""

    def step(self, image: Any) -> FramePrediction:
        """Run one frame; ``image`` is [H, W, 3] uint8 RGB (numpy), preprocessed by the backbone."""
        ...

    def snapshot_state(self) -> dict[str, torch.Tensor]:
        """The recurrent stream state as named CPU tensors (copies), keys within the
        ``model`` namespace."""
        ...

    def restore_state(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`snapshot_state`; the stream continues bit-identically. Every entry is
        checked first: an unknown or missing entry, another shape or dtype, NaN / inf raise
        (``KeyError`` / ``ValueError``) before anything changes."""
