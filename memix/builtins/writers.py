"""Built-in write-back modes: ``single`` and ``per_layer`` (docs/method.md §6).

Both are ordinary implementations of :class:`memix.protocols.Writer`: they say at which of the
adapter's points (state-decoder layer, commit) the session blends, and which pair; the blend
itself is :func:`memix.rule.blend`, with G computed by the policy's other components.

* ``single``: one blend per frame at the backbone's commit point, ``S_t = G ⊙ Ŝ_t +
  (1 − G) ⊙ S_{t−1}``. In CUT3R the commit comes after the heads, so frame t's outputs are
  unchanged and only frames t+1, … see the gated state.
* ``per_layer`` (paper "full-update" ablation): inside every state-decoder layer l the layer's
  output is blended with the layer's input, ``Sˡ ← Gˡ ⊙ Sˡ + (1 − Gˡ) ⊙ Sˡ⁻¹``, with the mask
  and gate recomputed from that layer's tensors (state side: the layer output or input; this
  layer's attention logits). For the **last** layer the blend sits **after** the final state
  norm (CUT3R: ``dec_norm_state``): the candidate is ``LN_s(S^L)`` and the "previous" is
  the (blended) input of the last layer, S^{L−1}. Because the image stream reads the state
  stream at every layer, this changes the current frame's outputs too. The commit then hands
  the candidate back unchanged.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from torch import Tensor

    from memix.adapter import StateSpec
    from memix.protocols import WriteFrame

__all__ = ["PerLayerWriter", "SingleWriter"]


class EmptyParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class SingleWriter:
    """Frame-level write-back at the commit point (the default)."""

    Params = EmptyParams
    layer_seams: ClassVar[bool] = False

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params

    def layer_blend(
        self, layer: int, layer_input: Tensor, layer_output: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        return None

    def commit_blend(
        self, prev_state: Tensor, candidate: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        return prev_state, candidate


class PerLayerWriter:
    """Write-back inside every state-decoder layer (see the module doc for the exact seat)."""

    Params = EmptyParams
    layer_seams: ClassVar[bool] = True

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params

    def layer_blend(
        self, layer: int, layer_input: Tensor, layer_output: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        return layer_input, layer_output

    def commit_blend(
        self, prev_state: Tensor, candidate: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        return None
