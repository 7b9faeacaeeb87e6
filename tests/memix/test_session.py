"""UpdateSession: masks, first-frame rule, overrides, diagnostics, snapshots, errors."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from memix.adapter import FrameTokens, StateSpec
from memix.errors import PolicyError
from memix.policy import UpdatePolicy, load_policy
from memix.session import UpdateSession

pytestmark = pytest.mark.usefixtures("one_torch_thread")


SPEC = StateSpec(num_tokens=12, dim=4, num_layers=2, grid=(3, 4), num_prefix_keys=1)


def _policy(**fields) -> UpdatePolicy:
    return UpdatePolicy.model_validate(fields)


def _tokens(prev, x, first=False):
    return FrameTokens(first, prev, lambda: x, lambda: x, lambda: torch.ones(x.shape[0], 3, 5))


def _step(session, prev, cand, x, first=False):
    session.begin_frame(_tokens(prev, x, first))
    return session.commit(prev, cand)


def _bits(t):
    return t.contiguous().view(torch.int32)


def _weird_prev(b, s, d, gen):
    prev = torch.randn(b, s, d, generator=gen)
    prev[:, ::3, 0] = float("nan")
    prev[:, 1::3, 1] = -0.0
    prev[:, 2::3, 2] = float("-inf")
    return prev


@settings(max_examples=30, deadline=None)
@given(
    b=st.integers(1, 3),
    k=st.integers(0, 12),
    seed=st.integers(0, 999),
    selector=st.sampled_from(["bottom_k", "top_k", "random_k"]),
    patches=st.sampled_from([None, 5, 12]),
    score=st.sampled_from(["dot", "cos"]),
)
def test_unselected_tokens_bit_identical_and_k_patches_written(
    b, k, seed, selector, patches, score
) -> None:

    partition = {"name": "contiguous", "params": {"num_patches": patches}}
    policy = _policy(
        score=score, selector={"name": selector, "params": {"k": k}}, partition=partition
    )
    n_patches = UpdateSession(_policy(partition=partition), SPEC).partition.num_patches
    if k > n_patches:  # an int k beyond the patches is refused, like an out-of-range anchor
        with pytest.raises(PolicyError, match=rf"k {k} is out of range"):
            UpdateSession(policy, SPEC)
        return
    session = UpdateSession(policy, SPEC)
    gen = torch.Generator().manual_seed(seed)
    prev = _weird_prev(b, 12, 4, gen)
    cand = torch.randn(b, 12, 4, generator=gen)
    x = torch.randn(b, 6, 4, generator=gen)
    out = _step(session, prev, cand, x)
    mask = session.last_step.mask
    assert torch.equal(_bits(out[~mask]), _bits(prev[~mask]))
    assert torch.equal(_bits(out[mask]), _bits(cand[mask]))
    pot = session.partition.patch_of_token
    for i in range(b):
        written_patches = torch.unique(pot[mask[i]])
        assert written_patches.numel() == k
        # whole patches only
        assert bool(mask[i][torch.isin(pot, written_patches)].all())


def test_bottom_k_uses_dot_of_candidate_with_mean_image_token() -> None:
    session = UpdateSession(_policy(selector={"name": "bottom_k", "params": {"k": 3}}), SPEC)
    gen = torch.Generator().manual_seed(0)
    prev, cand = torch.randn(2, 12, 4, generator=gen), torch.randn(2, 12, 4, generator=gen)
    x = torch.randn(2, 6, 4, generator=gen)
    _step(session, prev, cand, x)
    scores = (cand * x.mean(dim=1, keepdim=True)).sum(-1)
    torch.testing.assert_close(session.last_step.scores, scores)
    expect = torch.zeros(2, 12, dtype=torch.bool).scatter_(
        1, scores.topk(3, largest=False).indices, True
    )
    assert torch.equal(session.last_step.mask, expect)


def test_first_frame_rule_full_vs_masked() -> None:
    gen = torch.Generator().manual_seed(1)
    prev, cand = torch.randn(1, 12, 4, generator=gen), torch.randn(1, 12, 4, generator=gen)
    x = torch.randn(1, 6, 4, generator=gen)
    sel = {"name": "bottom_k", "params": {"k": 4}}
    full = UpdateSession(_policy(selector=sel, first_frame="full"), SPEC)
    masked = UpdateSession(_policy(selector=sel, first_frame="masked"), SPEC)
    assert torch.equal(_step(full, prev, cand, x, first=True), cand)
    assert full.last_step.scores is None
    assert int(_step(masked, prev, cand, x, first=True).ne(prev).any(-1).sum()) == 4
    assert int(_step(full, prev, cand, x).ne(prev).any(-1).sum()) == 4


def test_k_zero_freezes_and_k_all_equals_dense() -> None:
    gen = torch.Generator().manual_seed(2)
    prev = _weird_prev(2, 12, 4, gen)
    cand, x = torch.randn(2, 12, 4, generator=gen), torch.randn(2, 6, 4, generator=gen)
    none = UpdateSession(load_policy("ttt3r_memix_no_update"), SPEC)
    frozen = UpdateSession(_policy(selector={"name": "bottom_k", "params": {"k": 0}}), SPEC)
    # the no-update preset is first_frame: masked, so even frame 0 keeps S_{t-1}
    assert torch.equal(_bits(_step(none, prev, cand, x, first=True)), _bits(prev))
    assert torch.equal(_bits(_step(frozen, prev, cand, x)), _bits(prev))
    dense = UpdateSession(load_policy("cut3r_memix").override({"selector.params.k": 12}), SPEC)
    assert torch.equal(_bits(_step(dense, prev, cand, x, first=True)), _bits(cand))


def test_override_next_frame_mask_and_k_lapse_after_one_frame() -> None:
    session = UpdateSession(load_policy("cut3r_memix"), SPEC)  # k = 708/768 → 11 of 12
    gen = torch.Generator().manual_seed(3)
    prev, cand = torch.randn(1, 12, 4, generator=gen), torch.randn(1, 12, 4, generator=gen)
    x = torch.randn(1, 6, 4, generator=gen)
    mask = torch.zeros(12, dtype=torch.bool)
    mask[[0, 5]] = True
    session.override_next_frame(mask=mask)
    out = _step(session, prev, cand, x, first=True)
    assert torch.equal(session.last_step.mask[0], mask)
    assert torch.equal(out[0, mask], cand[0, mask]) and torch.equal(out[0, ~mask], prev[0, ~mask])
    session.override_next_frame(k=2)
    _step(session, prev, cand, x)
    assert int(session.last_step.mask.sum()) == 2
    _step(session, prev, cand, x)
    assert int(session.last_step.mask.sum()) == 11
    with pytest.raises(ValueError, match="BoolTensor"):
        session.override_next_frame(mask=torch.ones(5, dtype=torch.bool))
    cut3r = UpdateSession(load_policy("cut3r"), SPEC)
    with pytest.raises(ValueError, match="needs a k-selector"):
        cut3r.override_next_frame(k=3)


def test_diagnostics_counts_and_record() -> None:
    session = UpdateSession(load_policy("cut3r_memix"), SPEC, record=True)
    gen = torch.Generator().manual_seed(4)
    prev, x = torch.randn(2, 12, 4, generator=gen), torch.randn(2, 6, 4, generator=gen)
    for t in range(3):
        _step(session, prev, torch.randn(2, 12, 4, generator=gen), x, first=t == 0)
    d = session.diagnostics
    assert d.frames == 3 and len(d.masks) == 3 and len(d.gates) == 3
    assert torch.equal(d.write_counts, sum(m.long().sum(0) for m in d.masks))
    assert int(d.write_counts.sum()) == 3 * 2 * 11
    session.reset()
    assert session.diagnostics.frames == 3  # diagnostics survive a stream reset
    session.reset_diagnostics()
    assert session.diagnostics.frames == 0


def test_needs_attention_follows_components() -> None:
    assert not UpdateSession(load_policy("cut3r_memix"), SPEC).needs_attention
    assert UpdateSession(load_policy("ttt3r"), SPEC).needs_attention
    assert UpdateSession(load_policy("ttsa3r_memix"), SPEC).needs_attention
    assert UpdateSession(load_policy("ttt3r_memix_attn"), SPEC).needs_attention
    # attn score with a selector that reads no scores needs nothing
    assert not UpdateSession(_policy(score="attn", selector="all"), SPEC).needs_attention
    assert UpdateSession(load_policy("ttt3r_memix_per_layer"), SPEC).needs_layers


def test_attention_skipped_on_first_frames_when_unused() -> None:
    session = UpdateSession(load_policy("ttt3r"), SPEC)
    prev = torch.zeros(1, 12, 4)
    session.begin_frame(_tokens(prev, torch.zeros(1, 6, 4), first=True))
    # would fail the shape check if it were reduced: first-frame attention is ignored
    session.attention(0, torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 7, 2), 1.0)
    assert torch.equal(session.commit(prev, torch.ones(1, 12, 4)), torch.ones(1, 12, 4))
    assert session.last_step.attention_calls == 1


def test_snapshot_resume_is_bit_identical_random_k_and_ttsa3r() -> None:
    policy = load_policy("ttsa3r_memix").override(
        {"selector": {"name": "random_k", "params": {"k": 5}}}
    )
    gen = torch.Generator().manual_seed(5)
    frames = [
        (
            torch.randn(1, 12, 4, generator=gen),
            torch.randn(1, 6, 4, generator=gen),
            torch.randn(1, 2, 12, 3, generator=gen),
            torch.randn(1, 2, 7, 3, generator=gen),
        )
        for _ in range(6)
    ]

    def run(session, chunk, state):
        outs = []
        for cand, x, q, k in chunk:
            session.begin_frame(
                FrameTokens(
                    session.frame_index == 0,
                    state,
                    lambda x=x: x,
                    lambda x=x: x,
                    lambda x=x: x[:, :, :3] + 1,
                )
            )
            for layer in range(2):
                session.attention(layer, q * (layer + 1), k, 0.5)
            state = session.commit(state, cand)
            outs.append(state)
        return outs, state

    a = UpdateSession(policy, SPEC)
    s0 = torch.randn(1, 12, 4, generator=gen)
    full, _ = run(a, frames, s0)
    b = UpdateSession(policy, SPEC)
    first, mid = run(b, frames[:3], s0)
    snap = {k: v.clone() for k, v in b.snapshot_state().items()}
    assert any(k.startswith("gate.") for k in snap)
    c = UpdateSession(policy, SPEC)
    c.restore_state(snap)
    rest, _ = run(c, frames[3:], mid)
    for x, y in zip(full, first + rest):
        assert torch.equal(_bits(x), _bits(y))
    assert torch.equal(c.diagnostics.write_counts, a.diagnostics.write_counts)
    with pytest.raises(KeyError, match="lacks"):
        c.restore_state({})


def test_errors_name_the_problem() -> None:
    session = UpdateSession(load_policy("cut3r"), SPEC)
    x = torch.zeros(1, 12, 4)
    with pytest.raises(RuntimeError, match="begin_frame"):
        session.commit(x, x)
    session.begin_frame(_tokens(x, torch.zeros(1, 6, 4)))
    with pytest.raises(ValueError, match=r"\[B, S=12, D=4\]"):
        session.commit(x, torch.zeros(1, 11, 4))
    per_layer = UpdateSession(load_policy("ttt3r_memix_per_layer"), SPEC)
    per_layer.begin_frame(_tokens(x, torch.zeros(1, 6, 4)))
    with pytest.raises(RuntimeError, match="without any layer"):
        per_layer.commit(x, x)


@settings(max_examples=25, deadline=None)
@given(
    b=st.integers(1, 3),
    k=st.integers(0, 12),
    seed=st.integers(0, 999),
    gate=st.sampled_from(["ttt3r", "ttsa3r"]),
)
def test_gated_masks_keep_unselected_bits_and_soft_write_selected(b, k, seed, gate) -> None:
    session = UpdateSession(
        _policy(selector={"name": "bottom_k", "params": {"k": k}}, gate=gate), SPEC
    )
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(b, 6, 4, generator=gen)
    feat = [torch.randn(b, 6, 5, generator=gen) for _ in range(2)]
    prev = _weird_prev(b, 12, 4, gen)
    for t in range(2):
        cand = torch.randn(b, 12, 4, generator=gen)
        f = feat[t]
        session.begin_frame(FrameTokens(t == 0, prev, lambda: x, lambda: x, lambda f=f: f))
        for layer in range(2):
            q = torch.randn(b, 2, 12, 3, generator=gen)
            kk = torch.randn(b, 2, 7, 3, generator=gen)
            session.attention(layer, q, kk, 0.5)
        out = session.commit(prev, cand)
    step = session.last_step
    keep = ~step.mask
    assert torch.equal(_bits(out[keep]), _bits(prev[keep]))
    assert step.mask.sum(dim=1).tolist() == [k] * b
    g = step.gate[..., None]
    soft = (step.gate > 0) & (step.gate < 1)
    assert bool((step.gate[step.mask] > 0).all()) and bool((step.gate[keep] == 0).all())
    expect = cand * g + prev * (1 - g)
    assert torch.equal(_bits(out[soft]), _bits(expect[soft]))


def test_random_k_session_reset_reseeds_and_seed_changes_masks() -> None:
    policy = load_policy("ttt3r_memix_randomk").override({"gate": "none", "first_frame": "full"})
    gen = torch.Generator().manual_seed(6)
    prev, x = torch.randn(1, 12, 4, generator=gen), torch.randn(1, 6, 4, generator=gen)
    cands = [torch.randn(1, 12, 4, generator=gen) for _ in range(4)]

    def masks(session):
        out = []
        for t, c in enumerate(cands):
            _step(session, prev, c, x, first=t == 0)
            out.append(session.last_step.mask.clone())
        return out

    a = UpdateSession(policy, SPEC)
    first = masks(a)
    a.reset()
    assert all(torch.equal(m, n) for m, n in zip(first, masks(a)))
    other = masks(UpdateSession(policy.override({"seed": 1}), SPEC))
    assert not all(torch.equal(m, n) for m, n in zip(first[1:], other[1:]))
    assert all(int(m.sum()) == 11 for m in first[1:])


@pytest.mark.parametrize(
    ("key", "make", "message"),
    [
        ("write_counts", lambda t: t.float() + 0.5, "write_counts is float32; expected an integer"),
        (
            "write_counts",
            lambda t: t.index_fill(0, torch.tensor([2]), -1),
            "write_counts holds -1; expected an integer tensor of counts ≥ 0",
        ),
        ("frame_index", lambda t: t - 9, "frame_index is -6; expected an integer scalar ≥ 0"),
        ("frame_index", lambda t: t.double(), "frame_index is float64; expected an integer"),
        ("diagnostic_frames", lambda t: t[None], "diagnostic_frames has shape (1,); expected"),
        ("generator", lambda t: t[:10], "generator is uint8 (10,); expected the CPU generator"),
        ("generator", torch.zeros_like, "generator is not a valid CPU generator state"),
        ("gate.prev_feat", lambda t: t * float("nan"), "gate.prev_feat holds NaN or inf values"),
    ],
)
def test_an_unfit_session_snapshot_is_refused_before_anything_changes(key, make, message) -> None:
    from memix.errors import InputError

    gen = torch.Generator().manual_seed(3)
    x = torch.randn(1, 12, 4, generator=gen)
    a = UpdateSession(load_policy("ttsa3r_memix"), SPEC)
    for first in (True, False, False):
        a.begin_frame(_tokens(x, torch.randn(1, 6, 4, generator=gen), first))
        for layer in range(2):  # q [B, H, S, d], k [B, H, 1 + N, d] (N = 3 image tokens)
            a.attention(layer, torch.randn(1, 2, 12, 3), torch.randn(1, 2, 4, 3), 0.5)
        a.commit(x, x + 1)
    snap = a.snapshot_state()
    snap[key] = make(snap[key])
    b = UpdateSession(load_policy("ttsa3r_memix"), SPEC)
    before = b.snapshot_state()
    with pytest.raises(InputError) as exc:
        b.restore_state(snap)
    assert str(exc.value).startswith("session snapshot: ") and message in str(exc.value)
    after = b.snapshot_state()
    assert after.keys() == before.keys()
    assert all(torch.equal(after[k], before[k]) for k in before)
