"""What score and gate components see: :class:`ScoreContext` / :class:`GateContext`.

One :class:`UpdateContext` is built per decision (once per frame for the ``single`` writer, once
per state-decoder layer for ``per_layer``). Tensor sources from the adapter are lazy and cached,
so a component pays only for what it reads.

Shapes: B batch, S state tokens, D state width, N image tokens, E encoder width,
K attention keys (``StateSpec.num_prefix_keys`` prefix keys first, then the N image tokens).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import Tensor

    from memix.adapter_types import FrameTokens, StateSpec
    from memix.records import StepRecord

__all__ = [
    "AttentionStats",
    "FrameState",
    "GateContext",
    "LazyTensor",
    "ScoreContext",
    "UpdateContext",
]


class AttentionStats:
    """State→image cross-attention logits reduced on the fly.

    Attributes:
        logit_mean: [B, S] float32, mean over the reported layers, heads and all K keys of
            ``scale · q·k`` (TTT3R's statistic before its sigmoid), or None if not accumulated.
        logit_head_mean_per_key: [B, S, K] float32, mean over the reported layers and heads
            (TTSA3R's attention term before the absolute value), or None if not accumulated.
        layers: number of layers reduced into these statistics.
    """

    __slots__ = ("layers", "logit_head_mean_per_key", "logit_mean")

    def __init__(
        self,
        logit_mean: Tensor | None,
        logit_head_mean_per_key: Tensor | None,
        layers: int,
    ) -> None:
        self.logit_mean = logit_mean
        self.logit_head_mean_per_key = logit_head_mean_per_key
        self.layers = layers


class UpdateContext:
    """Read-only view of one update decision.

    Attributes:
        prev_state: the state before the write, [B, S, D]: S_{t−1} for the ``single`` writer,
            the layer's input state for ``per_layer``.
        candidate: the proposed state, [B, S, D]: Ŝ_t (after the final state norm) for
            ``single``; the layer's output for ``per_layer`` (after the final norm on the last
            layer).
        first_frame: True on the first frame of a stream / after a reset.
        frame_index: 0-based count of frames committed by this session since its last reset.
        layer: the state-decoder layer index for ``per_layer`` decisions, else None.
        spec: the backbone's :class:`~memix.adapter.StateSpec`.
        attention: reduced attention statistics for this decision (all layers reported so far
            this frame for ``single``, only this layer for ``per_layer``), or None if nothing
            was reported.
    """

    def __init__(
        self,
        *,
        prev_state: Tensor,
        candidate: Tensor,
        first_frame: bool,
        frame_index: int,
        spec: StateSpec,
        image_tokens: Callable[[], Tensor],
        decoded_tokens: Callable[[], Tensor],
        encoder_tokens: Callable[[], Tensor],
        attention: AttentionStats | None = None,
        layer: int | None = None,
    ) -> None:
        self.prev_state = prev_state
        self.candidate = candidate
        self.first_frame = first_frame
        self.frame_index = frame_index
        self.spec = spec
        self.attention = attention
        self.layer = layer
        self._image_tokens = image_tokens
        self._decoded_tokens = decoded_tokens
        self._encoder_tokens = encoder_tokens

    def image_tokens(self) -> Tensor:
        """X_t, [B, N, D]: projected image tokens (no prefix tokens). Cached per frame."""
        return self._image_tokens()

    def decoded_tokens(self) -> Tensor:
        """Y_t, [B, N, D]: decoded image-stream tokens after the final norm (no prefix tokens).

        Only available once the decoder has run (i.e. for the ``single`` writer)."""
        return self._decoded_tokens()

    def encoder_tokens(self) -> Tensor:
        """The raw encoder output, [B, N, E]. Cached per frame."""
        return self._encoder_tokens()

    @property
    def logit_mean(self) -> Tensor | None:
        """[B, S] mean over layers/heads/keys of the cross-attention logits, or None."""
        return None if self.attention is None else self.attention.logit_mean

    @property
    def logit_head_mean_per_key(self) -> Tensor | None:
        """[B, S, K] mean over layers/heads of the cross-attention logits, or None."""
        return None if self.attention is None else self.attention.logit_head_mean_per_key

    def describe(self) -> str:
        """Short location string for error messages (frame and layer)."""
        where = f"frame {self.frame_index}"
        if self.layer is not None:
            where += f", layer {self.layer}"
        return where


ScoreContext = UpdateContext
"""What a score component receives (same object as :data:`GateContext`)."""

GateContext = UpdateContext
"""What a gate component receives (same object as :data:`ScoreContext`)."""


class LazyTensor:
    """Memoise a zero-argument tensor source for the duration of one frame."""

    __slots__ = ("_fn", "_name", "_value")

    def __init__(self, fn: Callable[[], Tensor] | None, name: str) -> None:
        self._fn = fn
        self._name = name
        self._value: Tensor | None = None

    def __call__(self) -> Tensor:
        if self._value is None:
            if self._fn is None:
                raise RuntimeError(f"{self._name} are not available outside a frame")
            self._value = self._fn()
        return self._value


@dataclass
class FrameState:
    """The session's scratch state for the frame in progress (between begin_frame and commit)."""

    tokens: FrameTokens
    first: bool
    image: LazyTensor
    decoded: LazyTensor
    encoder: LazyTensor
    attn_active: bool
    override_mask: Tensor | None
    override_k: int | None
    attention_calls: int = 0
    attention_shapes: list[tuple[tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)
    layer_records: list[StepRecord] = field(default_factory=list)
    layer_calls: int = 0
