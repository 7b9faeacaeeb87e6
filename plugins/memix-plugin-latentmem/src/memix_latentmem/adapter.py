"""The LatentMem hook file: where memix finds the seams of a :class:`latentmem.LatentMem`.

LatentMem's code is untouched; every seam is a PyTorch module hook on the model *instance*:

==========================  ==============================  =================================
seam                        hook                            engine call
==========================  ==============================  =================================
frame start                 pre-hook on the model           first frame ⇔ ``memory is None``
patch tokens X_t / enc      forward hooks on ``token_proj``  (captured for the lazy sources)
                            and ``encoder``
decoder start               pre-hook on ``memory_blocks[0]`` ``begin_frame`` (S_{t−1} = input)
cross-attention logits      pre-hook on each                ``attention`` (q, k from the
                            ``memory_blocks[i].cross_attn``  module's ``in_proj`` weights)
per-layer write-back        forward hook on each            ``layer``
                            ``memory_blocks[i]``
decoded tokens Y_t          forward hook on ``readout_norm`` (captured)
commit                      forward hook on the model       ``commit``; returns new memory
==========================  ==============================  =================================

The memory has no final norm, so the last memory block's output *is* the candidate Ŝ_t.
The readout reads the committed-to-be candidate, so (as in CUT3R) a frame-level write-back
changes only later frames, while ``per_layer`` also changes the current frame's outputs.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from memix.adapter import BackboneAdapter, FrameTokens, Removable, StateSpec, UpdateEngine
from torch import nn

_MHA_SIGNATURE = inspect.signature(nn.MultiheadAttention.forward)


def mha_query_key(
    mha: nn.MultiheadAttention, query: torch.Tensor, key: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Recompute the projected, head-split q [B, H, S, d_h] and k [B, H, K, d_h] of ``mha``.

    Works from the module's own weights (packed ``in_proj_weight`` or separate
    ``q_proj_weight``/``k_proj_weight``), so the logits ``scale · q kᵀ`` are those the module's
    softmax sees. Returns ``(q, k, scale)``.
    """
    d, h = mha.embed_dim, mha.num_heads
    if mha._qkv_same_embed_dim:
        w_q, w_k = mha.in_proj_weight[:d], mha.in_proj_weight[d : 2 * d]
    else:
        w_q, w_k = mha.q_proj_weight, mha.k_proj_weight
    bias = mha.in_proj_bias
    b_q, b_k = (None, None) if bias is None else (bias[:d], bias[d : 2 * d])
    if not mha.batch_first:
        query, key = query.transpose(0, 1), key.transpose(0, 1)
    q, k = F.linear(query, w_q, b_q), F.linear(key, w_k, b_k)
    if mha.bias_k is not None:  # add_bias_kv appends one learned key
        k = torch.cat([k, mha.bias_k.expand(k.shape[0], 1, d)], dim=1)
    dh = d // h
    q = q.unflatten(-1, (h, dh)).transpose(1, 2)
    k = k.unflatten(-1, (h, dh)).transpose(1, 2)
    return q, k, dh**-0.5


class LatentMemAdapter(BackboneAdapter):
    """Hook file for :class:`latentmem.LatentMem` (adapter API v1)."""

    name = "latentmem"

    def matches(self, model: nn.Module) -> bool:
        """True for LatentMem instances (checked by class, without importing latentmem)."""
        return type(model).__name__ == "LatentMem" and hasattr(model, "memory_blocks")

    def state_spec(self, model: nn.Module) -> StateSpec:
        """S latent tokens of width D, rewritten by ``memory_depth`` blocks; no 2D layout."""
        cfg = model.config
        return StateSpec(cfg.num_latents, cfg.width, len(model.memory_blocks), None, 0)

    def install(self, model: nn.Module, engine: UpdateEngine) -> Sequence[Removable]:
        """Install the seams of the table in the module docstring on ``model``."""
        blocks = list(model.memory_blocks)
        frame: dict[str, Any] = {}
        signature = inspect.signature(model.forward)

        def start(_m: nn.Module, args: tuple, kwargs: dict) -> None:
            bound = signature.bind(*args, **kwargs)
            frame.clear()
            frame["first"] = bound.arguments.get("memory") is None

        def keep(key: str) -> Any:
            def hook(_m: nn.Module, _args: tuple, out: torch.Tensor) -> None:
                frame[key] = out

            return hook

        def begin(_m: nn.Module, args: tuple) -> None:
            frame["prev"] = args[0]
            engine.begin_frame(
                FrameTokens(
                    first_frame=frame["first"],
                    prev_state=args[0],
                    image_tokens=lambda: frame["x"],
                    decoded_tokens=lambda: frame["y"],
                    encoder_tokens=lambda: frame["enc"],
                )
            )

        def commit(_m: nn.Module, _args: tuple, out: tuple) -> tuple:
            outputs, candidate = out
            return outputs, engine.commit(frame["prev"], candidate)

        handles: list[Removable] = []
        try:  # a model missing a seam must be left as it was
            handles.append(model.register_forward_pre_hook(start, with_kwargs=True))
            handles.append(model.encoder.register_forward_hook(keep("enc")))
            handles.append(model.token_proj.register_forward_hook(keep("x")))
            handles.append(blocks[0].register_forward_pre_hook(begin))
            handles.append(model.readout_norm.register_forward_hook(keep("y")))
            handles.append(model.register_forward_hook(commit))
            for i, block in enumerate(blocks):
                if engine.needs_attention:
                    hook = self._attention_hook(engine, i)
                    handles.append(
                        block.cross_attn.register_forward_pre_hook(hook, with_kwargs=True)
                    )
                if engine.needs_layers:
                    handles.append(block.register_forward_hook(self._layer_hook(engine, i)))
        except Exception:
            for h in reversed(handles):
                h.remove()
            raise
        return handles

    @staticmethod
    def _attention_hook(engine: UpdateEngine, layer: int) -> Any:
        def hook(mha: nn.MultiheadAttention, args: tuple, kwargs: dict) -> None:
            call = _MHA_SIGNATURE.bind(mha, *args, **kwargs).arguments
            q, k, scale = mha_query_key(mha, call["query"], call["key"])
            engine.attention(layer, q, k, scale)

        return hook

    @staticmethod
    def _layer_hook(engine: UpdateEngine, layer: int) -> Any:
        def hook(_m: nn.Module, args: tuple, out: torch.Tensor) -> torch.Tensor:
            return engine.layer(layer, args[0], out)

        return hook

    # ---- construction and streaming ------------------------------------------------

    def configs(self) -> Sequence[str]:
        """The named LatentMem configurations."""
        from latentmem import CONFIGS

        return tuple(CONFIGS)

    def build(
        self, config: str | None = None, weights: str | None = None, **options: Any
    ) -> nn.Module:
        """A LatentMem in eval mode; ``weights``: optional safetensors file of its state dict."""
        from memix_latentmem.streaming import build_model

        return build_model(config, weights, **options)

    def streamer(self, model: nn.Module) -> Any:
        """A :class:`memix_latentmem.streaming.LatentMemStreamer` that carries the memory."""
        from memix_latentmem.streaming import LatentMemStreamer

        return LatentMemStreamer(model)
