"""memix.rule: exact blend, patch scores with torch.chunk semantics, token masks."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from memix import rule

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous().view(torch.int32)


def test_blend_copies_prev_bit_exactly_where_gate_is_zero() -> None:
    prev = torch.tensor([[[float("nan"), -0.0], [1.0, 2.0], [float("inf"), -0.0]]])
    cand = torch.tensor([[[5.0, 6.0], [7.0, 8.0], [9.0, 10.0]]])
    gate = torch.tensor([[0.0, 1.0, 0.0]])
    out = rule.blend(prev, cand, gate)
    assert torch.equal(_bits(out[0, 0]), _bits(prev[0, 0]))  # NaN and -0.0 survive
    assert torch.equal(_bits(out[0, 2]), _bits(prev[0, 2]))
    assert torch.equal(out[0, 1], cand[0, 1])


def test_blend_takes_candidate_exactly_where_gate_is_one() -> None:
    prev = torch.tensor([[[float("nan"), 1.0]]])
    cand = torch.tensor([[[-0.0, 3.0]]])
    out = rule.blend(prev, cand, torch.ones(1, 1))
    assert torch.equal(_bits(out), _bits(cand))  # 1·Ŝ + 0·NaN would be NaN


def test_blend_fractional_matches_cut3r_arithmetic_and_does_not_mutate() -> None:
    g = torch.Generator().manual_seed(0)
    prev = torch.randn(2, 5, 3, generator=g)
    cand = torch.randn(2, 5, 3, generator=g)
    gate = torch.rand(2, 5, generator=g)
    p0, c0 = prev.clone(), cand.clone()
    out = rule.blend(prev, cand, gate)
    m = gate[..., None]
    assert torch.equal(out, cand * m + prev * (1 - m))
    assert torch.equal(prev, p0) and torch.equal(cand, c0)


@settings(max_examples=40, deadline=None)
@given(s=st.integers(1, 40), p=st.integers(1, 50), b=st.integers(1, 3), seed=st.integers(0, 99))
def test_patch_scores_equal_torch_chunk_means(s: int, p: int, b: int, seed: int) -> None:
    scores = torch.randn(b, s, generator=torch.Generator().manual_seed(seed))
    pot, n = rule.contiguous_patch_of_token(s, p)
    chunks = torch.chunk(scores, min(p, s), dim=1)
    assert n == len(chunks)
    expect = torch.stack([c.mean(dim=1) for c in chunks], dim=1)
    got = rule.patch_scores(scores, pot, n)
    torch.testing.assert_close(got, expect, rtol=1e-6, atol=1e-6)
    # every token maps to the chunk torch.chunk puts it in
    sizes = [c.shape[1] for c in chunks]
    assert torch.equal(pot, torch.repeat_interleave(torch.arange(n), torch.tensor(sizes)))


def test_patch_scores_identity_partition_is_exact() -> None:
    scores = torch.randn(2, 7)
    pot, n = rule.contiguous_patch_of_token(7, 7)
    assert torch.equal(rule.patch_scores(scores, pot, n), scores)


def test_token_mask_expands_patches() -> None:
    pot, n = rule.contiguous_patch_of_token(7, 3)  # chunk 3: [0,0,0,1,1,1,2]
    patch = torch.tensor([[True, False, True], [False, True, False]])
    got = rule.token_mask(patch, pot)
    expect = torch.tensor([[1, 1, 1, 0, 0, 0, 1], [0, 0, 0, 1, 1, 1, 0]], dtype=torch.bool)
    assert n == 3 and torch.equal(got, expect)


def test_combine_mask_and_gate() -> None:
    mask = torch.tensor([[True, False, True]])
    beta = torch.tensor([[0.3, 0.9, float("nan")]])
    g = rule.combine_mask_and_gate(mask, beta, torch.float32)
    assert g[0, 1].item() == 0.0 and g[0, 0].item() == torch.tensor(0.3).item()
    assert torch.equal(rule.combine_mask_and_gate(mask, None, torch.float32), mask.float())


def test_blend_is_differentiable_and_exact_with_grad() -> None:
    prev = torch.tensor([[[float("nan"), -0.0], [1.0, 2.0]]], requires_grad=True)
    cand = torch.tensor([[[5.0, 6.0], [7.0, 8.0]]], requires_grad=True)
    gate = torch.tensor([[0.0, 0.25]])
    out = rule.blend(prev, cand, gate)
    assert torch.equal(_bits(out[0, 0].detach()), _bits(prev[0, 0].detach()))
    out[0, 1].sum().backward()
    assert cand.grad[0, 1].tolist() == [0.25, 0.25] and cand.grad[0, 0].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("path", ["rows", "branch_free"])
@pytest.mark.parametrize("kind", ["binary", "soft", "mostly_kept"])
def test_both_blend_implementations_agree_bit_exactly(path, kind) -> None:
    gen = torch.Generator().manual_seed(7)
    prev = torch.randn(2, 9, 5, generator=gen)
    prev[:, ::2, 0] = float("nan")
    prev[:, 1::2, 1] = -0.0
    cand = torch.randn(2, 9, 5, generator=gen)
    cand[:, ::3, 2] = -0.0
    cand[:, 1::3, 3] = float("inf")
    if kind == "binary":
        gate = (torch.rand(2, 9, generator=gen) > 0.5).float()
    elif kind == "soft":
        gate = torch.rand(2, 9, generator=gen)
        gate[:, :3] = 0.0
        gate[:, 3:5] = 1.0
    else:
        gate = torch.zeros(2, 9)
        gate[0, 4] = 1.0
    g = gate[..., None]
    fn = rule._blend_rows if path == "rows" else rule._blend_branch_free
    out = fn(prev, cand, g, g == 0, g == 1)
    scratch = torch.full_like(prev, 123.0)
    assert torch.equal(_bits(fn(prev, cand, g, g == 0, g == 1, scratch)), _bits(out))
    keep, take = gate == 0, gate == 1
    assert torch.equal(_bits(out[keep]), _bits(prev[keep]))
    assert torch.equal(_bits(out[take]), _bits(cand[take]))
    soft = ~(keep | take)
    mixed = cand * g + prev * (1 - g)
    assert torch.equal(_bits(out[soft]), _bits(mixed[soft]))
