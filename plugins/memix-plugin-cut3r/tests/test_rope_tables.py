"""The cached, one-pass RoPE is bit-identical to the per-half ``rotate_half`` formula.

The reference below is the formula evaluated op by op as the official PyTorch fallback does
it (angles in float32 rounded to the q/k dtype, cos/sin in that dtype, ``t·cos +
rotate_half(t)·sin`` per half, in that dtype); the model's RoPE must give the same bits for
both precisions, any layout of the input, negative positions, and position sets that change
between calls (the cache must never answer for other positions).
"""

from __future__ import annotations

import pytest
import torch

from memix_cut3r.model import rope as rope_module
from memix_cut3r.model.rope import RoPE2D


def _reference(rope: RoPE2D, tokens: torch.Tensor, pos: torch.Tensor, dtype: torch.dtype):
    def rotate_half(x):
        x1, x2 = x[..., : x.shape[-1] // 2], x[..., x.shape[-1] // 2 :]
        return torch.cat((-x2, x1), dim=-1)

    t = tokens.to(dtype)
    inv = rope.inv_freq(t.shape[-1] // 2, t.device)
    halves = []
    for half, axis in zip(t.chunk(2, dim=-1), (0, 1), strict=True):
        ang = pos[:, :, axis].to(torch.float32)[..., None] * inv
        ang = torch.cat((ang, ang), dim=-1).to(dtype)[:, None]
        halves.append(half * ang.cos() + rotate_half(half) * ang.sin())
    return torch.cat(halves, dim=-1).to(tokens.dtype)


SHAPES = [(1, 16, 196, 64), (1, 16, 768, 48), (2, 12, 197, 64), (1, 4, 13, 8), (3, 2, 5, 12)]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16])
@pytest.mark.parametrize("shape", SHAPES)
def test_bit_identical_to_the_per_half_formula(shape, dtype):
    B, H, N, d = shape
    g = torch.Generator().manual_seed(N * d)
    rope = RoPE2D(100.0)
    pos = torch.randint(-1, 40, (B, N, 2), generator=g)
    t = torch.randn(B, H, N, d, generator=g) * 3
    ref = _reference(rope, t, pos, dtype)
    assert torch.equal(rope(t, pos, dtype), ref)
    assert torch.equal(rope(t, pos, dtype), ref)  # second call: from the cache
    # a strided q view, as the fused qkv projection gives it
    qkv = torch.randn(B, N, 3, H, d, generator=g).transpose(1, 3)
    out = rope(qkv[:, :, 0], pos, dtype)
    assert torch.equal(out, _reference(rope, qkv[:, :, 0], pos, dtype))
    # contiguous as the formula's result: a later q·k matmul then sums in the same order
    assert out.is_contiguous()


def test_changed_positions_of_the_same_shape_are_not_answered_from_the_cache():
    rope = RoPE2D(100.0)
    g = torch.Generator().manual_seed(1)
    t = torch.randn(1, 2, 6, 8, generator=g)
    pos_a = torch.randint(0, 9, (1, 6, 2), generator=g)
    pos_b = pos_a.flip(1)
    a = rope(t, pos_a)
    b = rope(t, pos_b)
    assert torch.equal(a, _reference(rope, t, pos_a, torch.float32))
    assert torch.equal(b, _reference(rope, t, pos_b, torch.float32))
    assert not torch.equal(a, b)
    pos_a[0, 0] = 7  # mutating a caller's tensor in place must not poison the cache
    assert torch.equal(rope(t, pos_a), _reference(rope, t, pos_a, torch.float32))


def test_the_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(rope_module, "_TABLES_KEPT", 3)
    rope = RoPE2D(100.0)
    t = torch.randn(1, 1, 4, 8)
    for i in range(10):
        rope(t, torch.full((1, 4, 2), i))
        rope(torch.randn(1, 1, 4 + i, 8), torch.zeros(1, 4 + i, 2, dtype=torch.long))
    assert len(rope._tables) <= 3
    assert all(len(v) <= 3 for v in rope._tables.values())
