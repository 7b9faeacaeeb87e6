"""Selectors: exact counts, anchors, per-item independence, seeded reproducibility."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from memix.adapter import StateSpec
from memix.builtins.selectors import (
    AllSelector,
    BottomKSelector,
    KParams,
    NoneSelector,
    RandomKSelector,
    TopKSelector,
    resolve_k,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


SPEC = StateSpec(num_tokens=8, dim=4, num_layers=2)
K_SELECTORS = [BottomKSelector, TopKSelector, RandomKSelector]


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _make(cls, k, anchor=None):
    return cls(KParams(k=k, anchor=anchor), SPEC)


@settings(max_examples=60, deadline=None)
@given(
    b=st.integers(1, 4),
    p=st.integers(1, 40),
    k=st.integers(0, 45),
    use_anchor=st.booleans(),
    seed=st.integers(0, 1000),
    which=st.sampled_from(K_SELECTORS),
)
def test_exactly_k_per_item_and_anchor_never(b, p, k, use_anchor, seed, which) -> None:
    anchor = seed % p if use_anchor else None
    sel = _make(which, k, anchor)
    scores = torch.randn(b, p, generator=_gen(seed))
    mask = sel(scores, _gen(seed))
    eligible = p - (anchor is not None)
    expect = max(0, min(k, eligible))
    assert mask.dtype == torch.bool and mask.shape == (b, p)
    assert mask.sum(dim=1).tolist() == [expect] * b
    if anchor is not None:
        assert not mask[:, anchor].any()


@settings(max_examples=40, deadline=None)
@given(b=st.integers(2, 4), p=st.integers(2, 30), seed=st.integers(0, 1000))
def test_bottom_and_top_k_pick_extremes_per_item_independently(b, p, seed) -> None:
    k = max(1, p // 3)
    scores = torch.randn(b, p, generator=_gen(seed))
    for cls, largest in ((BottomKSelector, False), (TopKSelector, True)):
        sel = _make(cls, k)
        mask = sel(scores, _gen())
        for i in range(b):
            chosen = scores[i][mask[i]]
            rest = scores[i][~mask[i]]
            if rest.numel():
                if largest:
                    assert chosen.min() >= rest.max()
                else:
                    assert chosen.max() <= rest.min()
            # item i alone gives the same row: batch items are independent
            assert torch.equal(sel(scores[i : i + 1], _gen())[0], mask[i])
            # changing another item's scores does not change item i
            other = scores.clone()
            other[(i + 1) % b] = torch.randn(p, generator=_gen(seed + 1))
            assert torch.equal(sel(other, _gen())[i], mask[i])


def test_bottom_k_is_memix_topk_largest_false() -> None:
    scores = torch.tensor([[0.5, -1.0, 3.0, 0.1, 2.0], [9.0, 8.0, 7.0, 6.0, 5.0]])
    mask = _make(BottomKSelector, 2)(scores, _gen())
    assert mask.tolist() == [
        [False, True, False, True, False],
        [False, False, False, True, True],
    ]
    top = _make(TopKSelector, 2)(scores, _gen())
    assert top.tolist() == [[False, False, True, False, True], [True, True, False, False, False]]


def test_anchor_excluded_even_when_it_scores_lowest() -> None:
    scores = torch.tensor([[-5.0, 1.0, 2.0, 3.0]])
    mask = _make(BottomKSelector, 2, anchor=0)(scores, _gen())
    assert mask.tolist() == [[False, True, True, False]]
    assert _make(BottomKSelector, 10, anchor=0)(scores, _gen()).tolist() == [
        [False, True, True, True]
    ]
    with pytest.raises(ValueError, match="anchor 4 is out of range"):
        _make(BottomKSelector, 1, anchor=4)(scores, _gen())


@settings(max_examples=30, deadline=None)
@given(b=st.integers(1, 4), p=st.integers(3, 50), seed=st.integers(0, 10_000))
def test_random_k_same_seed_same_masks_other_seed_differs(b, p, seed) -> None:
    sel = _make(RandomKSelector, p // 2)
    zeros = torch.zeros(b, p)
    g1, g2 = _gen(seed), _gen(seed)
    a = [sel(zeros, g1) for _ in range(4)]
    c = [sel(zeros, g2) for _ in range(4)]
    assert all(torch.equal(x, y) for x, y in zip(a, c))
    # another seed: with p = 3, k = 1 there are only 3 masks, so 4 draws of two seeds agree
    # with probability 3^-4; over 64 draws that is 3^-64
    g1, g3 = _gen(seed), _gen(seed + 1)
    a = [sel(zeros, g1) for _ in range(64)]
    d = [sel(zeros, g3) for _ in range(64)]
    assert not all(torch.equal(x, y) for x, y in zip(a, d))


def test_random_k_pinned_masks_for_seed_0() -> None:
    # literal values: a change of algorithm or generator shows up here, on every machine
    mask = _make(RandomKSelector, 3)(torch.zeros(2, 8), _gen(0))
    assert mask.int().tolist() == [[0, 1, 0, 0, 0, 1, 0, 1], [1, 1, 0, 0, 0, 0, 0, 1]]


def test_random_k_known_values_for_seed_0() -> None:
    # pins the draw (torch.rand on a CPU generator + topk): same masks on every machine
    mask = _make(RandomKSelector, 3)(torch.zeros(2, 8), _gen(0))
    draw = torch.rand(2, 8, generator=_gen(0))
    expect = torch.zeros(2, 8, dtype=torch.bool).scatter_(1, draw.topk(3, dim=1).indices, True)
    assert torch.equal(mask, expect)


def test_random_k_is_roughly_uniform_and_items_differ() -> None:
    sel = _make(RandomKSelector, 2)
    g = _gen(3)
    counts = torch.zeros(10)
    differ = 0
    for _ in range(500):
        m = sel(torch.zeros(2, 10), g)
        counts += m[0].float()
        differ += int(not torch.equal(m[0], m[1]))
    assert counts.min() > 60 and counts.max() < 140  # expected 100 each
    assert differ > 400


@pytest.mark.parametrize(
    ("k", "p", "count"),
    [(708, 768, 708), ("708/768", 768, 708), ("708/768", 56, 52), (0.5, 10, 5), (1.0, 7, 7)],
)
def test_resolve_k(k, p, count) -> None:
    assert resolve_k(k, p) == count


@pytest.mark.parametrize(
    ("k", "p", "count"),
    # exact halves of the decimal written, rounded half to even; the binary doubles of these
    # k lie just above (0.45, 0.05) or below (0.35, 0.15, 0.95) the decimal
    [(0.45, 10, 4), (0.35, 10, 4), (0.15, 10, 2), (0.05, 10, 0), (0.95, 10, 10), (0.1, 5, 0)],
)
def test_float_k_rounds_the_decimal_written_half_to_even(k, p, count) -> None:
    assert resolve_k(k, p) == count
    assert _make(BottomKSelector, k)(torch.randn(1, p, generator=_gen()), _gen()).sum() == count


@pytest.mark.parametrize(
    "bad",
    [
        {"k": 1.5},
        {"k": 0.0},
        {"k": -3},  # a typo for 3: it used to write nothing, silently
        {"k": "a/b"},
        {"k": "3/0"},
        {"k": "3/2"},  # a ratio above 1, like the float 1.5 above
        {"k": True},
        {"k": 3, "anchor": -1},
        {"k": 3, "extra": 1},
    ],
)
def test_k_params_rejects(bad) -> None:
    with pytest.raises(ValidationError):
        KParams(**bad)


def test_all_and_none() -> None:
    scores = torch.randn(3, 5)
    assert AllSelector(AllSelector.Params(), SPEC)(scores, _gen()).all()
    assert not NoneSelector(NoneSelector.Params(), SPEC)(scores, _gen()).any()


def test_a_ratio_k_above_one_is_refused_like_a_float_one() -> None:
    with pytest.raises(ValueError, match=r"k '769/768': a ratio .* must be at most 1"):
        resolve_k("769/768", 768)
    assert resolve_k("768/768", 768) == 768 and resolve_k("0/768", 768) == 0


def test_a_number_yaml_read_as_text_is_explained() -> None:
    """PyYAML (YAML 1.1) reads ``k: 1e-3`` as the string '1e-3'."""
    with pytest.raises(ValidationError, match=r"write it as a decimal \(0\.001\) or as 1\.0e-3"):
        KParams(k="1e-3")
