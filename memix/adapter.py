"""The hook-file contract: what a backbone adapter tells the memix core (adapter API v2).

A backbone adopts MeMix by shipping one *hook file*: a :class:`BackboneAdapter` subclass.
The adapter knows **where** things are in its model; the core (:class:`UpdateEngine`,
implemented in :mod:`memix.session`) knows **what** to do with them. The model's own code
never imports memix.

Per frame, an attached adapter drives the engine in this order::

    engine.begin_frame(FrameTokens(...))           # once, before the state decoder runs
    engine.attention(layer, q, k, scale, ...)      # per state-decoder layer, only if
                                                   #   engine.needs_attention
    x_out = engine.layer(layer, x_in, x_out)       # per state-decoder layer, only if
                                                   #   engine.needs_layers
    new_state = engine.commit(prev_state, cand)    # once, at the backbone's commit point

and hands ``new_state`` back to the model in place of the candidate state. Which of these
points blend, and what, is the policy's writer's choice (:class:`memix.protocols.Writer`):
``single`` blends ``G ⊙ Ŝ_t + (1 − G) ⊙ S_{t−1}`` at ``commit`` (G = 0 tokens copied bit-exactly
from ``S_{t−1}``), ``per_layer`` inside every layer, returning the candidate unchanged at
``commit`` (which still records diagnostics). The backbone's own masks (CUT3R:
``img_mask & update``, ``reset``) apply after ``commit``. The engine's full contract is
:class:`memix.protocols.UpdateEngine` (re-exported here).

Shapes: B batch, S state tokens, D state width, N image tokens, E encoder width,
H heads, K attention keys (image-stream tokens, including any prefix tokens such as CUT3R's
pose token), d_h head width.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

from memix.adapter_types import (  # re-exported: plugin authors import them from here
    FramePrediction,
    FrameTokens,
    Lazy,
    Removable,
    StateSpec,
    StreamingBackbone,
)
from memix.protocols import UpdateEngine

if TYPE_CHECKING:
    from torch import nn

    from memix.slots import StateSlot

__all__ = [
    "ADAPTER_API_VERSION",
    "SUPPORTED_ADAPTER_API_VERSIONS",
    "BackboneAdapter",
    "FramePrediction",
    "FrameTokens",
    "Lazy",
    "Removable",
    "StateSpec",
    "StreamingBackbone",
    "UpdateEngine",
]

ADAPTER_API_VERSION = 2
"""Version of this contract. Adapters declare the version they implement in ``api_version``."""
SUPPORTED_ADAPTER_API_VERSIONS = (1, 2)
"""Versions :func:`memix.attach` accepts. v2 adds state slots (:meth:`BackboneAdapter.state_slots`,
``engine.commit_slot``) and the prefix read (``engine.prefix_read_mask``); a v1 adapter keeps
working unchanged (its only slot is the token state)."""


class BackboneAdapter:
    """Base class of every hook file. Subclass it, set ``name``, implement the methods.

    Registered through the ``register_backbones`` hook with a lazy ``"module:attr"`` target,
    so registering imports neither torch nor the model.
    """

    name: ClassVar[str] = ""
    api_version: ClassVar[int] = ADAPTER_API_VERSION

    def matches(self, model: nn.Module) -> bool:
        """Return True if this adapter can attach to ``model`` (e.g. by class name)."""
        raise NotImplementedError

    def state_spec(self, model: nn.Module) -> StateSpec:
        """Describe the model's state (sizes, grid, prefix keys)."""
        raise NotImplementedError

    def install(self, model: nn.Module, engine: UpdateEngine) -> Sequence[Removable]:
        """Install the seams on this model *instance* and return their handles.

        Must install attention capture only if ``engine.needs_attention`` and layer seams only
        if ``engine.needs_layers``. Must not edit the model's class or source, and
        must leave the model exactly as it was once every handle is removed.
        """
        raise NotImplementedError

    def state_slots(self, model: nn.Module) -> Sequence[StateSlot]:
        """Adapter API v2: every recurrent memory of ``model`` a policy can address, the token
        state first (:class:`memix.slots.StateSlot`: name, per-item shape, where written).

        The default declares the token state alone (named ``"state"``); a backbone with more
        memories overrides it and writes each extra slot through ``engine.commit_slot``."""
        from memix.slots import token_state_slot

        return (token_state_slot(self.state_spec(model)),)

    # ---- optional: construction and streaming, used by `memix run/eval/demo/check` ----

    def configs(self) -> Sequence[str]:
        """Named configurations this backbone can build (e.g. ``"cut3r-224-linear"``)."""
        return ()

    default_weights: ClassVar[str | None] = None
    """The name (a key of :meth:`named_weights`) of the weights ``memix run / eval / bench /
    check`` use when neither ``--weights`` nor ``--config`` is given; None → seeded random
    weights of the default configuration (with a note saying so)."""

    def named_weights(self) -> Mapping[str, str]:
        """Weights files shipped with the backbone, by name → path (e.g. CUT3R's
        ``"cut3r-synth-tiny"``). Each name is accepted wherever a weights path is."""
        return {}

    def resolve_weights(self, weights: str | None) -> str | None:
        """``weights`` as a path: a name of :meth:`named_weights` becomes its file (an existing
        file of that name wins); anything else is returned unchanged."""
        if weights is None:
            return None
        import os

        named = self.named_weights()
        text = os.fspath(weights)
        if text in named and not os.path.exists(text):
            return str(named[text])
        return weights

    def build(
        self, config: str | None = None, weights: str | None = None, **options: Any
    ) -> nn.Module:
        """Construct a model from a named configuration and optional weights file."""
        raise NotImplementedError(f"backbone {self.name!r} does not support building models")

    def streamer(self, model: nn.Module) -> StreamingBackbone:
        """Wrap a model for frame-by-frame inference (see :class:`StreamingBackbone`)."""
        raise NotImplementedError(f"backbone {self.name!r} does not support streaming")
