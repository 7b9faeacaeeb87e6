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
    """The statistics a score or gate needs: none unless ``needs_attention``, else its declared
    ``attention_statistics`` (:mod:`memix.protocols`)."""
    if not component.needs_attention:
        return frozenset()
    return frozenset(component.attention_statistics)


def _key_means(k: Tensor, weights: Tensor) -> Tensor:
    """``mean_keys(k_h)`` per head as [B·H, 1, d_h]: one batched GEMV over the flattened heads
    (a view for contiguous [B, H, K, d_h] and for head-interleaved [B, K, H, d_h] memory, what
    ``reshape + transpose`` produces). ``weights`` is [1, K] filled with 1/K."""
    b, h, n_keys, d = k.shape
    if k.transpose(1, 2).is_contiguous():
        kbar = torch.matmul(weights, k.transpose(1, 2).reshape(b, n_keys, h * d))  # [B, 1, H·d]
        return kbar.view(b * h, 1, d)
    return torch.matmul(weights, k.reshape(b * h, n_keys, d))


def _is_interleaved(q: Tensor) -> bool:
    """q [B, H, S, d_h] lies in [B, S, H, d_h] memory (and not also in [B, H, S, d_h])."""
    return q.transpose(1, 2).is_contiguous() and not q.is_contiguous()


def logit_key_mean(q: Tensor, k: Tensor, weights: Tensor, scale: float = 1.0) -> Tensor:
    """``scale · Σ_h mean_keys(q_h · k_hᵀ) = Σ_h q_h · (scale · mean_keys(k_h))`` as [B, S].

    Args:
        q: [B, H, S, d_h]; k: [B, H, K, d_h]; weights: [1, K] filled with 1/K.
        scale: folded into the [B, H, d_h] key means (cheaper than scaling [B, S]).

    Query products: for head-interleaved q one flat GEMV over H·d_h; for contiguous q one
    batched ``k̄_h q_hᵀ`` row-times-matrix product (MKL streams q once, about twice as fast as
    ``q_h k̄_h`` with a one-column right-hand side), then a sum over the heads.
    """
    b, h, s, d = q.shape
    kbar = _key_means(k, weights)
    if scale != 1.0:
        kbar.mul_(scale)
    if _is_interleaved(q):
        flat = q.transpose(1, 2).reshape(b, s, h * d)
        return torch.matmul(flat, kbar.view(b, h * d, 1)).view(b, s)
    per_head = torch.bmm(kbar, q.reshape(b * h, s, d).transpose(1, 2))  # [B·H, 1, S]
    return per_head.view(b, h, s).sum(dim=1)


def logit_head_sum_per_key(q: Tensor, k: Tensor) -> Tensor:
    """``Σ_h q_h k_hᵀ`` as [B, S, K] (one GEMM over the concatenated heads). Not scaled."""
    return torch.einsum("bhsd,bhkd->bsk", q, k)


class AttentionAccumulator:
    """Per-frame sums of the requested statistics over the reported layers.

    Args:
        statistics: names from :data:`KNOWN_STATISTICS` to accumulate.
        num_tokens: S, checked against every q.
        keep_layers: also keep each layer's own statistics (for ``per_layer`` decisions).

    Without ``keep_layers`` the logit mean is accumulated inside the GEMM
    (``acc += α · k̄ qᵀ`` with α = scale / H, MKL's ``beta = 1``): per layer that is two
    memory-bound GEMVs and nothing else; the heads are summed once, in :meth:`frame_stats`.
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
        self._fused_mean = LOGIT_MEAN in statistics and not keep_layers
        self._weights: dict[tuple[int, torch.device, torch.dtype], Tensor] = {}
        self._mean_weights: dict[tuple[int, int, torch.device, torch.dtype], Tensor] = {}
        self._plans: dict[tuple[Any, ...], tuple[bool, bool, Tensor]] = {}
        self._checked_shapes: tuple[torch.Size, torch.Size] | None = None
        self.start_frame()

    def start_frame(self) -> None:
        """Forget the previous frame's sums."""
        self._sums: dict[str, Tensor] = {}
        # fused logit-mean sums: [B·H, 1, S] for contiguous q, [B, S, 1] for interleaved q
        self._mean_acc: dict[tuple[bool, int], Tensor] = {}
        self._batch: int | None = None
        self.layers = 0
        self.per_layer: dict[int, AttentionStats] = {}

    def _key_weights(self, k: Tensor) -> Tensor:
        key = (k.shape[2], k.device, k.dtype)
        w = self._weights.get(key)
        if w is None:
            w = torch.full((1, k.shape[2]), 1.0 / k.shape[2], dtype=k.dtype, device=k.device)
            self._weights = {key: w}
        return w

    def _check(self, layer: int, q: Tensor, k: Tensor) -> None:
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

    def _plan(self, q: Tensor, k: Tensor) -> tuple[Tensor, Tensor, bool, Tensor]:
        """Per-layout views for the fused mean: (k as [B·H, K, d] or [B, K, H·d], the matching
        key weights expanded for ``bmm``, whether q is head-interleaved, and q's GEMM operand:
        [B·H, d, S] or [B, S, H·d]). The layout tests run once per (shape, stride) pair."""
        b, h, s, d = q.shape
        n_keys = k.shape[2]
        layout = (q.shape, q.stride(), k.shape, k.stride(), q.device, q.dtype)
        cached = self._plans.get(layout)
        if cached is None:
            k_inter = bool(k.transpose(1, 2).is_contiguous())
            q_inter = _is_interleaved(q)
            batch = b if k_inter else b * h
            w = self._key_weights(k).expand(batch, 1, n_keys)
            cached = self._plans[layout] = (k_inter, q_inter, w)
            if len(self._plans) > 8:
                self._plans = {layout: cached}
        k_inter, q_inter, w = cached
        k3 = k.transpose(1, 2).reshape(b, n_keys, h * d) if k_inter else k.reshape(b * h, n_keys, d)
        if q_inter:
            q3 = q.transpose(1, 2).reshape(b, s, h * d)
        else:
            q3 = q.reshape(b * h, s, d).transpose(1, 2)
        return k3, w, q_inter, q3

    def _accumulate_mean(self, q: Tensor, k: Tensor, alpha: float) -> None:
        """``acc += alpha · k̄_h q_hᵀ`` for every head, in place (see the class doc)."""
        b, h, s, d = q.shape
        k3, w, interleaved, q3 = self._plan(q, k)
        kbar = torch.bmm(w, k3)  # [B·H, 1, d] or [B, 1, H·d]: the key means
        key = (interleaved, b * h)
        acc = self._mean_acc.get(key)
        if interleaved:
            if acc is None:
                acc = self._mean_acc[key] = q.new_zeros(b, s, 1)
            acc.baddbmm_(q3, kbar.view(b, h * d, 1), alpha=alpha)
        else:
            if acc is None:
                acc = self._mean_acc[key] = q.new_zeros(b * h, 1, s)
            acc.baddbmm_(kbar.view(b * h, 1, d), q3, alpha=alpha)

    def add(self, layer: int, q: Tensor, k: Tensor, scale: float) -> None:
        """Reduce one layer's ``scale · q kᵀ`` into the sums (float32, no autograd)."""
        shapes = (q.shape, k.shape)
        if shapes != self._checked_shapes:  # validate once per shape pair, not per layer
            self._check(layer, q, k)
            self._checked_shapes = shapes
        if self._batch is None:
            self._batch = q.shape[0]
        elif q.shape[0] != self._batch:
            raise ValueError(
                f"attention(layer={layer}): batch {q.shape[0]} differs from earlier layers' "
                f"{self._batch} this frame"
            )
        with torch.no_grad():
            if q.dtype != torch.float32:
                q = q.to(torch.float32)
            if k.dtype != torch.float32:
                k = k.to(torch.float32)
            factor = float(scale) / q.shape[1]
            stats: dict[str, Tensor] = {}
            if self._fused_mean:
                self._accumulate_mean(q, k, factor)
            elif LOGIT_MEAN in self.statistics:
                stats[LOGIT_MEAN] = logit_key_mean(q, k, self._key_weights(k), factor)
            if LOGIT_HEAD_MEAN_PER_KEY in self.statistics:
                stats[LOGIT_HEAD_MEAN_PER_KEY] = logit_head_sum_per_key(q, k).mul_(factor)
            for name, value in stats.items():
                prev = self._sums.get(name)
                if prev is None:
                    # per_layer keeps each layer's own tensor: the running sum is a copy
                    self._sums[name] = value.clone() if self.keep_layers else value
                elif prev.shape != value.shape:
                    raise ValueError(
                        f"attention(layer={layer}): {name} shape {tuple(value.shape)} differs "
                        f"from earlier layers' {tuple(prev.shape)} this frame"
                    )
                else:
                    prev.add_(value)
        self.layers += 1
        if self.keep_layers:
            self.per_layer[layer] = AttentionStats(
                stats.get(LOGIT_MEAN), stats.get(LOGIT_HEAD_MEAN_PER_KEY), 1
            )

    def _fused_logit_mean(self) -> Tensor | None:
        """The fused sums' mean over layers: for contiguous q, heads summed and divided by the
        layer count in one batched GEMV (the GEMM kernel is already warm from the layers, two
        cold elementwise kernels are not)."""
        b, s, n = self._batch, self.num_tokens, self.layers
        total: Tensor | None = None
        for (interleaved, bh), acc in self._mean_acc.items():
            assert b is not None
            if interleaved:
                part = acc.view(b, s) / float(n)
            else:
                h = bh // b
                key = (h, n, acc.device, acc.dtype)
                w = self._mean_weights.get(key)
                if w is None:
                    w = torch.full((1, h), 1.0 / n, dtype=acc.dtype, device=acc.device)
                    self._mean_weights = {key: w}
                part = torch.matmul(w, acc.view(b, h, s)).view(b, s)
            total = part if total is None else total + part
        return total

    def frame_stats(self) -> AttentionStats | None:
        """Means over the layers reported so far this frame (None if none were)."""
        if self.layers == 0:
            return None
        n = float(self.layers)
        if self._fused_mean:
            mean = self._fused_logit_mean()
        else:
            mean = self._sums.get(LOGIT_MEAN)
            mean = None if mean is None else mean / n
        per_key = self._sums.get(LOGIT_HEAD_MEAN_PER_KEY)
        return AttentionStats(
            mean,
            None if per_key is None else per_key / n,
            self.layers,
        )
