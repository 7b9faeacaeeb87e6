"""Built-in write-back modes: ``single`` and ``per_layer`` (docs/method.md §6).

A writer only declares *where* the blend happens; the blend itself is
:func:`memix.rule.blend`, applied by :class:`memix.session.UpdateSession`.

* ``single``: one blend per frame at the backbone's commit point, ``S_t = G ⊙ Ŝ_t +
  (1 − G) ⊙ S_{t−1}``. In CUT3R the commit comes after the heads, so frame t's outputs are
  unchanged and only frames t+1, … see the gated state.
* ``per_layer`` (paper "full-update" ablation): inside every state-decoder layer l the layer's
  output is blended with the layer's input, ``Sˡ ← Gˡ ⊙ Sˡ + (1 − Gˡ) ⊙ Sˡ⁻¹``, with the mask
  and gate recomputed from that layer's tensors (state side: the layer output or input; this
  layer's attention logits). For the **last** layer the blend sits **after** the final state
  norm (CUT3R: ``dec_norm_state``): the candidate is ``LN_s(S^L)`` and the "previous" is
  the (blended) input of the last layer, S^{L−1}. Because the image stream reads the state
  stream at every layer, this changes the current frame's outputs too. ``commit`` then returns
  the candidate unchanged.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Literal

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from memix.adapter import StateSpec

__all__ = ["PerLayerWriter", "SingleWriter"]


class EmptyParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class SingleWriter:
    """Frame-level write-back at the commit point (the default)."""

    Params = EmptyParams
    mode: ClassVar[Literal["single", "per_layer"]] = "single"

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params


class PerLayerWriter:
    """Write-back inside every state-decoder layer (see the module doc for the exact seat)."""

    Params = EmptyParams
    mode: ClassVar[Literal["single", "per_layer"]] = "per_layer"

    def __init__(self, params: EmptyParams, spec: StateSpec) -> None:
        self.params = params
