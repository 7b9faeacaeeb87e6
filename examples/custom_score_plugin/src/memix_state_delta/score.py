"""``state_delta``: r_j = ‖Ŝ_t[j] − S_{t−1}[j]‖_p, how far the decoder moved state token j."""

from typing import ClassVar

import torch
from memix.adapter import StateSpec
from memix.context import ScoreContext
from pydantic import BaseModel, ConfigDict


class StateDeltaScore:
    """[B, S] float32 norm of the proposed change of every state token.

    High = the frame wants to change the token a lot. With ``top_k`` the most-changed tokens
    are written; with ``bottom_k`` the most stable ones.
    """

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid", strict=True)
        p: float = 2.0
        """Order of the vector norm (2 = Euclidean, 1 = sum of absolute values)."""

    needs_attention: ClassVar[bool] = False
    attention_statistics: ClassVar[frozenset[str]] = frozenset()
    needs_decoded_tokens: ClassVar[bool] = False

    def __init__(self, params: Params, spec: StateSpec) -> None:
        self.p = params.p

    def __call__(self, ctx: ScoreContext) -> torch.Tensor:
        delta = ctx.candidate.float() - ctx.prev_state.float()
        return torch.linalg.vector_norm(delta, ord=self.p, dim=-1)
