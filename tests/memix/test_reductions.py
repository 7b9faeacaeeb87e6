"""memix.reductions: linear-algebra shortcuts equal the materialised logits, in every layout."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from memix.reductions import (
    AttentionAccumulator,
    logit_head_sum_per_key,
    logit_key_mean,
    statistics_needed,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _layout(t: torch.Tensor, interleaved: bool) -> torch.Tensor:
    """Same values; memory [B, N, H, d] (a reshape+transpose view) or contiguous [B, H, N, d]."""
    return t.transpose(1, 2).contiguous().transpose(1, 2) if interleaved else t.contiguous()


@settings(max_examples=30, deadline=None)
@given(
    b=st.integers(1, 3),
    h=st.integers(1, 4),
    s=st.integers(1, 20),
    n_keys=st.integers(1, 20),
    d=st.integers(1, 8),
    q_inter=st.booleans(),
    k_inter=st.booleans(),
    seed=st.integers(0, 99),
)
def test_reductions_match_materialized_logits(b, h, s, n_keys, d, q_inter, k_inter, seed):
    gen = torch.Generator().manual_seed(seed)
    q = _layout(torch.randn(b, h, s, d, generator=gen), q_inter)
    k = _layout(torch.randn(b, h, n_keys, d, generator=gen), k_inter)
    logits = q @ k.transpose(-1, -2)  # [B, H, S, K]
    w = torch.full((1, n_keys), 1.0 / n_keys)
    torch.testing.assert_close(
        logit_key_mean(q, k, w), logits.mean(-1).sum(1), atol=1e-5, rtol=1e-5
    )
    torch.testing.assert_close(logit_head_sum_per_key(q, k), logits.sum(1), atol=1e-5, rtol=1e-5)


def test_accumulator_means_over_layers_and_keeps_per_layer() -> None:
    gen = torch.Generator().manual_seed(0)
    acc = AttentionAccumulator(
        frozenset({"logit_mean", "logit_head_mean_per_key"}), 5, keep_layers=True
    )
    all_logits = []
    for layer in range(3):
        q, k = torch.randn(2, 4, 5, 3, generator=gen), torch.randn(2, 4, 7, 3, generator=gen)
        acc.add(layer, q, k, 0.5)
        all_logits.append((q @ k.transpose(-1, -2)) * 0.5)
    a = torch.stack(all_logits)  # [L, B, H, S, K]
    stats = acc.frame_stats()
    assert stats.layers == 3
    torch.testing.assert_close(stats.logit_mean, a.mean(dim=(0, 2, 4)), atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(
        stats.logit_head_mean_per_key, a.mean(dim=(0, 2)), atol=1e-6, rtol=1e-5
    )
    torch.testing.assert_close(
        acc.per_layer[1].logit_mean, a[1].mean(dim=(1, 3)), atol=1e-6, rtol=1e-5
    )
    acc.start_frame()
    assert acc.frame_stats() is None
    with pytest.raises(ValueError, match=r"expected q \[B, H, S=5, d_h\]"):
        acc.add(0, torch.zeros(1, 2, 4, 3), torch.zeros(1, 2, 7, 3), 1.0)
    with pytest.raises(ValueError, match="unknown attention statistics"):
        AttentionAccumulator(frozenset({"probs"}), 5, keep_layers=False)


def test_statistics_needed_reads_only_the_declared_members() -> None:
    class Off:
        needs_attention = False
        attention_statistics = frozenset()

    class Narrow:
        needs_attention = True
        attention_statistics = frozenset({"logit_mean"})

    assert statistics_needed(Off()) == frozenset()
    assert statistics_needed(Narrow()) == {"logit_mean"}
    # no defaults: a component without the protocol's members is not guessed at
    with pytest.raises(AttributeError):
        statistics_needed(object())
