"""``last_layers``: write back inside the last n state-decoder layers only.

Layers 0 .. L − n − 1 update the state in full (their output passes through, as in CUT3R);
each of the last n layers l blends ``Gˡ ⊙ Sˡ + (1 − Gˡ) ⊙ Sˡ⁻¹`` with G recomputed from that
layer's tensors, exactly like the built-in ``per_layer`` writer does in every layer (for the
last layer the output after the final state norm). The commit hands the candidate back.
With n = L it is ``per_layer``.
"""

from __future__ import annotations

from typing import ClassVar

from memix.adapter import StateSpec
from memix.protocols import WriteFrame
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor


class LastLayersWriter:
    """A :class:`memix.protocols.Writer` blending in the last ``n`` state-decoder layers."""

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid", strict=True)
        n: int = Field(1, ge=1)
        """How many of the last state-decoder layers blend (1 ≤ n ≤ L)."""

    layer_seams: ClassVar[bool] = True

    def __init__(self, params: Params, spec: StateSpec) -> None:
        if params.n > spec.num_layers:
            raise ValueError(
                f"n = {params.n} exceeds the backbone's {spec.num_layers} state-decoder layers "
                f"(valid: 1..{spec.num_layers})"
            )
        self.first_blended = spec.num_layers - params.n

    def layer_blend(
        self, layer: int, layer_input: Tensor, layer_output: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        if layer < self.first_blended:
            return None
        return layer_input, layer_output

    def commit_blend(
        self, prev_state: Tensor, candidate: Tensor, frame: WriteFrame
    ) -> tuple[Tensor, Tensor] | None:
        return None
