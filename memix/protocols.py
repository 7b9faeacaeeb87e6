"""The written contract of every memix extension point: one :class:`typing.Protocol` per kind.

A policy's five components (:class:`Score`, :class:`Partition`, :class:`Selector`,
:class:`Gate`, :class:`Writer`), the hook file of a backbone (:class:`Backbone`) and the core
side the hook file drives (:class:`UpdateEngine`) are specified here and nowhere else. The
update session (:mod:`memix.session`) uses only the members declared below, and the registry
checks every component against its kind's protocol when it builds it
(:func:`memix.contract.check_component`): a missing or mistyped member is a
:class:`memix.errors.ContractError` naming the member, the component and the plugin that
registered it.

Rules common to the five component kinds:

* **Construction.** A component class has a nested ``Params`` pydantic model (strict,
  ``extra="forbid"``; the policy's ``params`` are validated by it) and is built once per
  attachment as ``cls(params, spec)`` with the backbone's :class:`~memix.adapter.StateSpec`.
  ``__init__`` may refuse a spec by raising ``ValueError`` (shown as a policy error).
* **Declared members are facts, not hints.** Boolean flags are read once, when the session is
  built; a component must not change them afterwards.
* **Tensor work only.** ``__call__`` runs on every frame (every state-decoder layer for
  layer writers): no Python loop or allocation per token or per patch, no ``.item()`` /
  host synchronisation on the hot path, no global RNG (randomness comes only from the
  ``generator`` passed to a selector), no in-place change of any tensor it is given.
* **Per-stream memory** lives only in gates (``reset`` / ``snapshot_state`` /
  ``restore_state``); scores, partitions, selectors and writers are stateless across
  frames.

Shapes: B batch, S state tokens (``spec.num_tokens``), D state width, P patches
(``Partition.num_patches``), L state-decoder layers (``spec.num_layers``), H heads, K keys,
d_h head width. "Attention statistics" are the names in
:data:`memix.reductions.KNOWN_STATISTICS` (``logit_mean``, ``logit_head_mean_per_key``).

Extending a protocol: new members are only ever added with a documented behaviour for
components that predate them (see ``docs/architecture.md``); the adapter API version
(:data:`memix.adapter.ADAPTER_API_VERSION`) moves when :class:`Backbone` or
:class:`UpdateEngine` change incompatibly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Protocol

if TYPE_CHECKING:
    import torch
    from pydantic import BaseModel
    from torch import Tensor, nn

    from memix.adapter_types import FrameTokens, Removable, StateSpec, StreamingBackbone
    from memix.context import UpdateContext

__all__ = [
    "KINDS",
    "Backbone",
    "Gate",
    "Partition",
    "Score",
    "Selector",
    "UpdateEngine",
    "WriteFrame",
    "Writer",
]


class Score(Protocol):
    """How well each state token is aligned with the current observation (higher = better).

    Called once per decision (per frame for a commit blend, per state-decoder layer for a
    layer blend) unless the selector ignores scores (``needs_scores`` False) or the frame is
    written in full (first frame with ``first_frame: full``, or an external mask override).
    """

    Params: ClassVar[type[BaseModel]]
    needs_attention: bool
    """True iff ``__call__`` reads ``ctx.logit_mean`` / ``ctx.logit_head_mean_per_key``; only
    then do adapters capture attention."""
    attention_statistics: frozenset[str]
    """Which statistics it reads (empty iff ``needs_attention`` is False)."""
    needs_decoded_tokens: bool
    """True iff it reads ``ctx.decoded_tokens()`` (Y_t exists only after the whole decoder
    ran, so such a score cannot drive a layer blend; the session refuses that policy)."""

    def __call__(self, ctx: UpdateContext) -> Tensor:
        """Return float scores [B, S] on ``ctx.candidate``'s device (any float dtype)."""
        ...


class Partition(Protocol):
    """Groups state tokens into P patches; selection happens per patch.

    Read once, when the session is built."""

    Params: ClassVar[type[BaseModel]]
    patch_of_token: Tensor
    """LongTensor [S]: the patch of each token, values in ``0 .. num_patches − 1``, every
    patch non-empty."""
    num_patches: int
    """P ≥ 1."""


class Selector(Protocol):
    """Patch scores → which patches to write this decision."""

    Params: ClassVar[type[BaseModel]]
    needs_scores: bool
    """False when the mask ignores the scores (then no score is computed and the selector
    receives zeros)."""
    supports_k: bool
    """True iff ``__call__`` accepts the keyword ``k`` (a patch count for this decision; used by
    :meth:`memix.session.UpdateSession.override_next_frame`)."""

    def __call__(self, patch_scores: Tensor, generator: torch.Generator) -> Tensor:
        """Return the write mask BoolTensor [B, P] (True = write) for float32 scores [B, P].

        Randomness only from ``generator`` (a CPU generator, seeded from the policy per
        stream). A selector with ``supports_k`` is also called as
        ``selector(patch_scores, generator, k=k)``."""
        ...


class Gate(Protocol):
    """The soft gate β ∈ [0, 1] (TTT3R, TTSA3R) multiplied into the mask: G = M ⊙ β."""

    Params: ClassVar[type[BaseModel]]
    needs_attention: bool
    """True iff ``__call__`` reads attention statistics."""
    attention_statistics: frozenset[str]
    """Which statistics it reads (empty iff ``needs_attention`` is False)."""
    attention_on_first_frame: bool
    """False when the gate ignores attention on first frames (the session then skips the
    reduction there)."""

    def __call__(self, ctx: UpdateContext) -> Tensor | None:
        """Return β [B, S] (float, in [0, 1]) or None for all ones. Called once per decision,
        first frames included; may update the gate's per-stream memory."""
        ...

    def reset(self) -> None:
        """Forget the per-stream memory (a new stream starts). Called by the session's
        ``reset``."""

    def snapshot_state(self) -> dict[str, Tensor]:
        """The per-stream memory as named tensors (``{}`` when stateless)."""
        ...

    def restore_state(self, tensors: dict[str, Tensor]) -> None:
        """Restore :meth:`snapshot_state`; check every entry before changing anything and raise
        :class:`memix.errors.InputError` naming a bad one."""


@dataclass(frozen=True)
class WriteFrame:
    """What a writer knows about the frame being written.

    Attributes:
        frame_index: frames committed since the stream (re)started, 0-based.
        first_frame: the adapter's first-frame flag for this frame.
        num_layers: L, the backbone's state-decoder layers.
        layer_blends: layer blends already made this frame (at ``commit_blend``: all of them).
    """

    frame_index: int
    first_frame: bool
    num_layers: int
    layer_blends: int


class Writer(Protocol):
    """Where the write-back ``S ← G ⊙ Ŝ + (1 − G) ⊙ S_prev`` happens and what is blended.

    The adapter API exposes two points: after each state-decoder layer (only when the engine's
    ``needs_layers`` is True) and the frame's commit. At each, the session asks the writer for
    the pair to blend; ``None`` means "pass the model's tensor through unchanged" (no mask or
    gate is computed there). For each pair returned the session computes G from the policy's
    score, partition, selector and gate on that pair and returns the blend (G = 0 tokens copied
    bit-exactly from ``previous``).
    """

    Params: ClassVar[type[BaseModel]]
    layer_seams: bool
    """True iff :meth:`layer_blend` may return a pair; adapters then install layer seams."""

    def layer_blend(
        self, layer: int, layer_input: Tensor, layer_output: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        """At state-decoder layer ``layer`` (0-based): ``(previous, candidate)`` to blend, both
        [B, S, D] and shaped like ``layer_output``, or None. For the last layer adapters pass
        the output after the final state norm (:func:`memix.patching.install_layer_seams`).
        Never called when ``layer_seams`` is False."""
        ...

    def commit_blend(
        self, prev_state: Tensor, candidate: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        """At the commit point (S_{t−1}, Ŝ_t): ``(previous, candidate)`` to blend, or None to
        hand the candidate back unchanged."""
        ...


class UpdateEngine(Protocol):
    """The core side of the hook-file contract, implemented by :class:`memix.session.UpdateSession`.

    Per frame an attached adapter calls::

        engine.begin_frame(FrameTokens(...))          # once, before the state decoder runs
        engine.attention(layer, q, k, scale)          # per layer, only if needs_attention
        x_out = engine.layer(layer, x_in, x_out)      # per layer, only if needs_layers
        new_state = engine.commit(prev_state, cand)   # once, at the backbone's commit point

    and hands ``new_state`` to the model in place of the candidate. The backbone's own masks
    (CUT3R: ``img_mask & update``, ``reset``) apply after ``commit``.
    """

    needs_attention: bool
    """True when a component needs state→image cross-attention statistics; when False the
    adapter must capture nothing."""
    needs_layers: bool
    """True when the writer blends inside the state decoder; adapters install layer seams only
    then."""
    prefix_read: Literal["all", "selected"]
    """Adapter API v2: ``"selected"`` when the policy restricts the prefix queries' read of the
    state (:meth:`prefix_read_mask`); adapters install that seam only then."""

    def reset(self) -> None:
        """A new stream starts: forget per-stream policy state and reseed the generator."""

    def begin_frame(self, tokens: FrameTokens) -> None:
        """Start a frame, once before the first state-decoder layer (an unfinished previous
        frame is discarded)."""

    def attention(self, layer: int, q: Tensor, k: Tensor, scale: float) -> None:
        """Report one state-stream cross-attention: ``q`` [B, H, S, d_h] and ``k``
        [B, H, K, d_h] after positional rotation (the first ``spec.num_prefix_keys`` keys are
        prefix tokens), ``scale`` the softmax scale. Reduced on the fly; keep nothing."""

    def layer(self, layer: int, layer_input: Tensor, layer_output: Tensor) -> Tensor:
        """Per-layer write-back: returns the tensor the model uses in place of ``layer_output``
        ([B, S, D], same dtype/device). For the last layer ``layer_output`` is taken after
        the final state norm."""
        ...

    def commit(self, prev_state: Tensor, candidate: Tensor) -> Tensor:
        """Frame-level write-back: returns the state to use in place of ``candidate``
        ([B, S, D], same dtype and device; neither input is mutated). Ends the frame."""
        ...

    def commit_slot(self, name: str, prev: Tensor, candidate: Tensor) -> Tensor:
        """Adapter API v2 (:mod:`memix.slots`): the write-back of the extra state slot ``name``,
        called at the slot's write point after this frame's :meth:`commit` with the slot's
        previous value and the backbone's new one ([B, ...]); returns what the backbone writes
        instead of ``candidate`` (``candidate`` itself under the default ``dense`` rule). The
        backbone's own masks apply afterwards."""
        ...

    def prefix_read_mask(self) -> Tensor | None:
        """Adapter API v2 (:mod:`memix.prefix_read`): BoolTensor [B, S] of the state tokens the
        image stream's prefix queries (CUT3R: the pose token) may attend to this frame, or None
        for all. Valid after :meth:`begin_frame`."""
        ...


class Backbone(Protocol):
    """A hook file: what the core needs from a backbone (:class:`memix.adapter.BackboneAdapter`
    is the base class to subclass; docs/hook-file.md is the guide)."""

    name: ClassVar[str]
    api_version: ClassVar[int]

    def matches(self, model: nn.Module) -> bool:
        """Can this adapter attach to ``model``? Decided without importing anything heavy."""
        ...

    def state_spec(self, model: nn.Module) -> StateSpec:
        """Sizes, grid and prefix keys of the model's recurrent state."""
        ...

    def install(self, model: nn.Module, engine: UpdateEngine) -> Sequence[Removable]:
        """Install the seams on the instance (attention capture only if
        ``engine.needs_attention``, layer seams only if ``engine.needs_layers``); removing
        every returned handle restores the model exactly. Never edits the class or source."""
        ...

    def configs(self) -> Sequence[str]:
        """Named configurations :meth:`build` accepts (may be empty)."""
        ...

    def build(self, config: str | None = None, weights: str | None = None, **options: Any) -> Any:
        """A model from a configuration, a weights file and backbone options (unknown options
        are refused naming the valid ones)."""
        ...

    def streamer(self, model: nn.Module) -> StreamingBackbone:
        """Frame-by-frame inference on ``model`` (the ``model`` piece of a snapshot: its
        ``snapshot_state`` / ``restore_state`` hold the backbone's stream state only)."""
        ...

    default_weights: ClassVar[str | None]
    """The shipped weights name ``memix run / eval / bench / check`` use when neither weights
    nor a configuration is given (None: seeded random weights)."""

    def named_weights(self) -> Mapping[str, str]:
        """Shipped weights by name → file path (may be empty)."""
        ...

    def resolve_weights(self, weights: str | None) -> str | None:
        """``weights`` as a path: a name of :meth:`named_weights` becomes its file, anything
        else is returned unchanged."""
        ...


KINDS: dict[str, type] = {
    "score": Score,
    "partition": Partition,
    "selector": Selector,
    "gate": Gate,
    "writer": Writer,
}
"""Component kind (singular, as in policy fields) → its protocol."""
