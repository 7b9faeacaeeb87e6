"""On-the-fly reductions of state→image cross-attention logits (one layer at a time).

The statistics the built-in components use, never materialising more than one layer's
tensors, and nothing at all when no component asks:

* ``logit_mean`` [B, S]: mean over layers, heads and all K keys of ``scale · q·k``. By
  linearity ``mean_keys(q·k) = q·mean_keys(k)``, so each layer costs two GEMVs and no
  [B, H, S, K] tensor is ever formed.
* ``logit_head_mean_per_key`` [B, S, K]: mean over layers and heads (TTSA3R's attention term);
  ``Σ_h q_h k_hᵀ`` is one [B, S, H·d_h] × [B, H·d_h, K] product, so only [B, S, K] is formed.

Shapes: q [B, H, S, d_h] (after any positional rotation), k [B, H, K, d_h].
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from memix.context import AttentionStats

__all__ = [
    "KNOWN_STATISTICS",
    "LOGIT_HEAD_MEAN_PER_KEY",
    "LOGIT_MEAN",
    "AttentionAccumulator",
    "logit_head_sum_per_key",
    "logit_key_mean",
    "statistics_needed",
]

LOGIT_MEAN = "logit_mean"
LOGIT_HEAD_MEAN_PER_KEY = "logit_head_mean_per_key"
KNOWN_STATISTICS = frozenset({LOGIT_MEAN, LOGIT_HEAD_MEAN_PER_KEY})


def statistics_needed(component: Any) -> frozenset[str]:
    """The statistics a component needs: none unless ``needs_attention``; then its declared
    ``attention_statistics``, or all known ones when it declares none."""
    if not getattr(component, "needs_attention", False):
        return frozenset()
    declared = getattr(component, "attention_statistics", None)
    return frozenset(declared) if declared is not None else KNOWN_STATISTICS


def logit_key_mean(q: Tensor, k: Tensor, weights: Tensor) -> Tensor:
    """``Σ_h mean_keys(q_h · k_hᵀ) = Σ_h q_h · mean_keys(k_h)`` as [B, S], without logits.

    Args:
        q: [B, H, S, d_h]; k: [B, H, K, d_h]; weights: [1, K] filled with 1/K.

    Uses one flat GEMV when q/k are head-interleaved views ([B, S, H, d_h] memory, what
    ``reshape + transpose`` produces), else one batched GEMV over the heads. Not scaled.
    """
    b, h, s, d = q.shape
    n_keys = k.shape[2]
    if k.transpose(1, 2).is_contiguous():
        kbar = torch.matmul(weights, k.transpose(1, 2).reshape(b, n_keys, h * d))  # [B, 1, H·d]
    else:
        kbar = torch.matmul(weights, k.reshape(b * h, n_keys, d)).reshape(b, 1, h * d)
    if q.transpose(1, 2).is_contiguous():
        flat = q.transpose(1, 2).reshape(b, s, h * d)
        return torch.matmul(flat, kbar.reshape(b, h * d, 1)).reshape(b, s)
    per_head = torch.bmm(q.reshape(b * h, s, d), kbar.reshape(b * h, d, 1))
    return per_head.reshape(b, h, s).sum(dim=1)


def logit_head_sum_per_key(q: Tensor, k: Tensor) -> Tensor:
    """``Σ_h q_h k_hᵀ`` as [B, S, K] (one GEMM over the concatenated heads). Not scaled."""
    return torch.einsum("bhsd,bhkd->bsk", q, k)


class AttentionAccumulator:
    """Per-frame sums of the requested statistics over the reported layers.

    Args:
        statistics: names from :data:`KNOWN_STATISTICS` to accumulate.
        num_tokens: S, checked against every q.
        keep_layers: also keep each layer's own statistics (for ``per_layer`` decisions).
    """

    def __init__(self, statistics: frozenset[str], num_tokens: int, keep_layers: bool) -> None:
        unknown = set(statistics) - KNOWN_STATISTICS
        if unknown:
            raise ValueError(
                f"unknown attention statistics {sorted(unknown)}; known: {sorted(KNOWN_STATISTICS)}"
            )
        self.statistics = statistics
        self.num_tokens = num_tokens
        self.keep_layers = keep_layers
        self._weights: dict[tuple[int, torch.device, torch.dtype], Tensor] = {}
        self.start_frame()

    def start_frame(self) -> None:
        """Forget the previous frame's sums."""
        self._sums: dict[str, Tensor] = {}
        self.layers = 0
        self.per_layer: dict[int, AttentionStats] = {}

    def _key_weights(self, k: Tensor) -> Tensor:
        key = (k.shape[2], k.device, k.dtype)
        w = self._weights.get(key)
        if w is None:
            w = torch.full((1, k.shape[2]), 1.0 / k.shape[2], dtype=k.dtype, device=k.device)
            self._weights = {key: w}
        return w

    def add(self, layer: int, q: Tensor, k: Tensor, scale: float) -> None:
        """Reduce one layer's ``scale · q kᵀ`` into the sums (float32, no autograd)."""
        s = self.num_tokens
        if q.dim() != 4 or k.dim() != 4 or q.shape[2] != s or q.shape[:2] != k.shape[:2]:
            raise ValueError(
                f"attention(layer={layer}): expected q [B, H, S={s}, d_h] and k [B, H, K, d_h] "
                f"with matching B, H; got q {tuple(q.shape)}, k {tuple(k.shape)}"
            )
        if q.shape[3] != k.shape[3]:
            raise ValueError(
                f"attention(layer={layer}): q and k head widths differ ({q.shape[3]} vs "
                f"{k.shape[3]})"
            )
        with torch.no_grad():
            qf = q.detach().to(torch.float32)
            kf = k.detach().to(torch.float32)
            factor = float(scale) / q.shape[1]
            stats: dict[str, Tensor] = {}
            if LOGIT_MEAN in self.statistics:
                stats[LOGIT_MEAN] = logit_key_mean(qf, kf, self._key_weights(kf)) * factor
            if LOGIT_HEAD_MEAN_PER_KEY in self.statistics:
                stats[LOGIT_HEAD_MEAN_PER_KEY] = logit_head_sum_per_key(qf, kf) * factor
        for name, value in stats.items():
            prev = self._sums.get(name)
            if prev is not None and prev.shape != value.shape:
                raise ValueError(
                    f"attention(layer={layer}): {name} shape {tuple(value.shape)} differs from "
                    f"earlier layers' {tuple(prev.shape)} this frame"
                )
            self._sums[name] = value if prev is None else prev + value
        self.layers += 1
        if self.keep_layers:
            self.per_layer[layer] = AttentionStats(
                stats.get(LOGIT_MEAN), stats.get(LOGIT_HEAD_MEAN_PER_KEY), 1
            )

    def frame_stats(self) -> AttentionStats | None:
        """Means over the layers reported so far this frame (None if none were)."""
        if self.layers == 0:
            return None
        n = float(self.layers)
        mean = self._sums.get(LOGIT_MEAN)
        per_key = self._sums.get(LOGIT_HEAD_MEAN_PER_KEY)
        return AttentionStats(
            None if mean is None else mean / n,
            None if per_key is None else per_key / n,
            self.layers,
        )
