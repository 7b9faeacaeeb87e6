"""Scores (dot, cos, attn; all four feature sources) and partitions (contiguous, grid)."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from memix.adapter import StateSpec
from memix.builtins.partitions import ContiguousPartition, GridPartition
from memix.builtins.scores import AttnScore, CosScore, DotScore
from memix.builtins.writers import PerLayerWriter
from memix.context import AttentionStats, UpdateContext
from memix.errors import PolicyError
from memix.policy import build_components, load_policy
from memix.session import UpdateSession

SPEC = StateSpec(num_tokens=12, dim=4, num_layers=2, grid=(3, 4), num_prefix_keys=1)


def _ctx(prev, cand, x, y, mean=None) -> UpdateContext:
    return UpdateContext(
        prev_state=prev,
        candidate=cand,
        first_frame=False,
        frame_index=3,
        spec=SPEC,
        image_tokens=lambda: x,
        decoded_tokens=lambda: y,
        encoder_tokens=lambda: x,
        attention=None if mean is None else AttentionStats(mean, None, 2),
    )


@pytest.mark.parametrize("state", ["candidate", "previous"])
@pytest.mark.parametrize("tokens", ["image", "decoded"])
def test_dot_and_cos_feature_sources(state, tokens) -> None:
    gen = torch.Generator().manual_seed(0)
    prev, cand = torch.randn(2, 12, 4, generator=gen), torch.randn(2, 12, 4, generator=gen)
    x, y = torch.randn(2, 5, 4, generator=gen), torch.randn(2, 5, 4, generator=gen)
    ctx = _ctx(prev, cand, x, y)
    s_side = cand if state == "candidate" else prev
    t_side = x if tokens == "image" else y
    params = DotScore.Params(state=state, tokens=tokens)
    dot = DotScore(params, SPEC)(ctx)
    # linearity: ⟨S_j, mean_i x_i⟩ == mean_i ⟨S_j, x_i⟩
    pairwise = torch.einsum("bsd,bnd->bsn", s_side, t_side).mean(dim=-1)
    torch.testing.assert_close(dot, pairwise, atol=1e-5, rtol=1e-5)
    cos = CosScore(CosScore.Params(state=state, tokens=tokens), SPEC)(ctx)
    xbar = t_side.mean(dim=1, keepdim=True)
    expect = torch.nn.functional.cosine_similarity(s_side, xbar, dim=-1)
    torch.testing.assert_close(cos, expect, atol=1e-6, rtol=1e-5)
    assert dot.dtype == torch.float32 and dot.shape == (2, 12)


def test_attn_score_is_logit_mean_and_needs_attention() -> None:
    mean = torch.randn(1, 12)
    z = torch.zeros(1, 12, 4)
    score = AttnScore(AttnScore.Params(), SPEC)
    assert score.needs_attention and torch.equal(score(_ctx(z, z, z, z, mean)), mean)
    with pytest.raises(RuntimeError, match="attn score: no state→image cross-attention"):
        score(_ctx(z, z, z, z))


def test_score_params_are_strict() -> None:
    for bad in ({"state": "old"}, {"tokens": "pixels"}, {"temperature": 1.0}):
        with pytest.raises(ValidationError):
            DotScore.Params(**bad)


def test_contiguous_partition_follows_torch_chunk() -> None:
    p = ContiguousPartition(ContiguousPartition.Params(num_patches=5), SPEC)  # chunk 3 → 4
    assert p.num_patches == 4
    assert p.patch_of_token.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    one = ContiguousPartition(ContiguousPartition.Params(), SPEC)
    assert one.num_patches == 12 and one.patch_of_token.tolist() == list(range(12))
    assert ContiguousPartition(ContiguousPartition.Params(num_patches=99), SPEC).num_patches == 12
    with pytest.raises(ValidationError):
        ContiguousPartition.Params(num_patches=0)


def test_grid_partition_blocks_rows_and_cols() -> None:
    g = GridPartition(GridPartition.Params(block=(2, 2)), SPEC)  # 3x4 grid → 2x2 blocks
    assert g.num_patches == 4
    assert g.patch_of_token.reshape(3, 4).tolist() == [[0, 0, 1, 1], [0, 0, 1, 1], [2, 2, 3, 3]]
    g3 = GridPartition(GridPartition.Params(block=(1, 3)), SPEC)  # ragged last column
    assert g3.patch_of_token.reshape(3, 4).tolist() == [[0, 0, 0, 1], [2, 2, 2, 3], [4, 4, 4, 5]]
    with pytest.raises(ValueError, match="grid is None"):
        GridPartition(GridPartition.Params(block=(2, 2)), StateSpec(12, 4, 2))
    with pytest.raises(ValueError, match=r"expected rows = ceil\(12 / 3\) = 4"):
        GridPartition(GridPartition.Params(block=(1, 1)), StateSpec(12, 4, 2, grid=(2, 3)))


def test_grid_partition_with_a_partial_last_row_has_no_empty_patch() -> None:
    # CUT3R's layout: 768 tokens on a 28-wide grid = 27 full rows + 12 tokens.
    spec = StateSpec(768, 8, 2, grid=(28, 28))
    g = GridPartition(GridPartition.Params(block=(4, 4)), spec)
    counts = torch.bincount(g.patch_of_token, minlength=g.num_patches)
    assert g.num_patches == 7 * 7  # 7 block rows x 7 block cols, all populated
    assert int(counts.min()) > 0 and int(counts.sum()) == 768
    assert int(counts[-1]) == 3 * 4  # bottom-right block: rows 24-26 only (row 27 stops at col 12)
    small = StateSpec(10, 4, 2, grid=(4, 3))  # rows of 3: [0,1,2] [3,4,5] [6,7,8] [9]
    g1 = GridPartition(GridPartition.Params(block=(1, 2)), small)
    assert g1.patch_of_token.tolist() == [0, 0, 1, 2, 2, 3, 4, 4, 5, 6]
    assert g1.num_patches == 7


def test_grid_partition_in_a_session_writes_whole_blocks() -> None:
    policy = load_policy("cut3r_memix").override(
        {"partition": {"name": "grid", "params": {"block": [2, 2]}}, "selector.params.k": 1}
    )
    session = UpdateSession(policy, SPEC)
    from memix.adapter import FrameTokens

    gen = torch.Generator().manual_seed(1)
    prev, cand = torch.randn(1, 12, 4, generator=gen), torch.randn(1, 12, 4, generator=gen)
    x = torch.randn(1, 5, 4, generator=gen)
    session.begin_frame(FrameTokens(False, prev, lambda: x, lambda: x, lambda: x))
    session.commit(prev, cand)
    mask = session.last_step.mask.reshape(3, 4)
    blocks = session.partition.patch_of_token.reshape(3, 4)
    chosen = torch.unique(blocks[mask])
    assert chosen.numel() == 1 and torch.equal(mask, blocks == chosen)


def test_per_layer_with_decoded_tokens_is_refused_up_front() -> None:
    with pytest.raises(PolicyError, match=r"score\.params\.tokens: score 'dot': tokens 'decoded'"):
        load_policy("ttt3r_memix_per_layer").override({"score.params.tokens": "decoded"})
    # explicit components skip policy validation: the session refuses the pair itself, with a
    # user-facing PolicyError (the CLI prints it without a traceback)
    comps = build_components(load_policy("ttt3r_memix_src_cand_decoded"), SPEC)
    comps.writer = PerLayerWriter(PerLayerWriter.Params(), SPEC)
    with pytest.raises(PolicyError, match="decoded image tokens"):
        UpdateSession(None, SPEC, components=comps)
