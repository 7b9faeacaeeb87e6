"""Built-in score components: ``dot``, ``cos``, ``attn`` (docs/method.md §3.1).

A score maps an :class:`~memix.context.ScoreContext` to one float32 number per state token,
[B, S]; higher means "better aligned with the current frame". Selectors decide whether high or
low wins (``bottom_k`` writes the least aligned tokens).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Literal

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from torch import Tensor

    from memix.adapter import StateSpec
    from memix.context import ScoreContext

__all__ = ["AttnScore", "CosScore", "DotScore"]


class _FeatureParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    state: Literal["candidate", "previous"] = "candidate"
    """State side: the candidate Ŝ_t (default, as in MeMix's code) or the previous state S_{t−1}."""

    tokens: Literal["image", "decoded"] = "image"
    """Token side: projected image tokens X_t (default) or decoded image-stream tokens Y_t
    (only available to the ``single`` writer)."""


def _state_side(ctx: ScoreContext, which: str) -> Tensor:
    return ctx.candidate if which == "candidate" else ctx.prev_state


def _token_mean(ctx: ScoreContext, which: str) -> Tensor:
    import torch

    tokens = ctx.image_tokens() if which == "image" else ctx.decoded_tokens()
    if tokens.dim() != 3:
        raise ValueError(
            f"score: {which} tokens must be [B, N, D], got {tuple(tokens.shape)} ({ctx.describe()})"
        )
    return tokens.to(torch.float32).mean(dim=1)


class DotScore:
    """``r_j = ⟨S[j], x̄⟩`` with x̄ the mean over the N tokens (no scaling, no normalisation).

    With the defaults this is exactly MeMix's ``_mom_patch_gate`` score: the candidate Ŝ_t
    against the mean of ``decoder_embed(encoder tokens)``. By linearity it equals the mean of
    the token-pair dot products ⟨S[j], x_i⟩. Returns [B, S] float32.
    """

    Params = _FeatureParams
    needs_attention: ClassVar[bool] = False
    attention_statistics: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, params: _FeatureParams, spec: StateSpec) -> None:
        self.params = params
        self.spec = spec
        self.needs_decoded_tokens = params.tokens == "decoded"
        """True when the score reads Y_t (then it cannot drive the per_layer writer)."""

    def __call__(self, ctx: ScoreContext) -> Tensor:
        import torch

        state = _state_side(ctx, self.params.state).to(torch.float32)
        xbar = _token_mean(ctx, self.params.tokens)
        return torch.matmul(state, xbar.unsqueeze(-1)).squeeze(-1)


class CosScore:
    """Cosine of the state token and the mean token: ``⟨S[j]/‖S[j]‖, x̄/‖x̄‖⟩``.

    Our definition of the paper's "cos" ablation (not in the authors' code): the same vectors
    as :class:`DotScore`, each L2-normalised with ``eps = 1e-12`` (zero vectors score 0).
    Returns [B, S] float32 in [−1, 1].
    """

    Params = _FeatureParams
    needs_attention: ClassVar[bool] = False
    attention_statistics: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, params: _FeatureParams, spec: StateSpec) -> None:
        self.params = params
        self.spec = spec
        self.needs_decoded_tokens = params.tokens == "decoded"
        """True when the score reads Y_t (then it cannot drive the per_layer writer)."""

    def __call__(self, ctx: ScoreContext) -> Tensor:
        import torch
        import torch.nn.functional as F

        state = F.normalize(_state_side(ctx, self.params.state).to(torch.float32), dim=-1)
        xbar = F.normalize(_token_mean(ctx, self.params.tokens), dim=-1)
        return torch.matmul(state, xbar.unsqueeze(-1)).squeeze(-1)


class AttnParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    state: Literal["candidate", "previous"] = "candidate"
    """Kept for symmetry with ``dot``/``cos``; there is only one kind of logit (this frame's
    cross-attention of the previous state's queries), so both values give the same score."""


class AttnScore:
    """TTT3R's statistic before its sigmoid: mean over layers, heads and all K keys (prefix
    keys included) of the state-stream cross-attention logits ``scale · q·k``.

    Needs attention capture. Per-layer decisions see only that layer's logits. Returns
    [B, S] float32.
    """

    Params = AttnParams
    needs_attention: ClassVar[bool] = True
    attention_statistics: ClassVar[frozenset[str]] = frozenset({"logit_mean"})
    needs_decoded_tokens: ClassVar[bool] = False

    def __init__(self, params: AttnParams, spec: StateSpec) -> None:
        self.params = params
        self.spec = spec

    def __call__(self, ctx: ScoreContext) -> Tensor:
        mean = ctx.logit_mean
        if mean is None:
            raise RuntimeError(
                "attn score: no state→image cross-attention was reported for "
                f"{ctx.describe()}; the adapter must call engine.attention() for every "
                "state-decoder layer when engine.needs_attention is True"
            )
        return mean
