"""docs/method.md §10 equivalences and the hook-file contract on the real CUT3R backbone (tiny)."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("memix.session")

import memix
from memix.policy import list_presets

from memix_cut3r.adapter import Cut3rAdapter
from memix_cut3r.testing import make_views

S = 56  # cut3r-tiny state size


def run(model, views, policy=None, adapter=None):
    """Outputs and committed states per frame (policy attached only for the run)."""
    handle = None
    if policy is not None:
        policy = memix.load_policy(policy) if isinstance(policy, str) else policy
        handle = memix.attach(model, policy, adapter=adapter or Cut3rAdapter())
    outs, states, records = [], [], []
    try:
        with torch.no_grad():
            rs = model.initial_state(1)
            states.append(rs.state_feat)
            for v in views:
                res, rs = model.forward_step(v, rs)
                outs.append(res)
                states.append(rs.state_feat)
                if handle is not None:
                    records.append(handle.session.last_step)
    finally:
        if handle is not None:
            handle.detach()
    return outs, states, records


def assert_bitwise(a, b):
    assert a.dtype == b.dtype and a.shape == b.shape
    assert torch.equal(a.view(torch.int32), b.view(torch.int32))


@pytest.fixture(scope="module")
def views():
    return make_views(5, reset={}, update={})


@pytest.fixture(scope="module")
def baseline(tiny_linear, views):
    return run(tiny_linear, views)


def test_cut3r_policy_equals_plain_model(tiny_linear, views, baseline):
    outs, states, _ = run(tiny_linear, views, "cut3r")
    for a, b in zip(states, baseline[1], strict=True):
        assert_bitwise(a, b)
    for o, r in zip(outs, baseline[0], strict=True):
        for k in r:
            assert_bitwise(o[k], r[k])


def test_cut3r_memix_with_k_equal_S_equals_cut3r(tiny_linear, views, baseline):
    pol = memix.load_policy("cut3r_memix").override({"selector.params.k": S})
    _, states, recs = run(tiny_linear, views, pol)
    for a, b in zip(states, baseline[1], strict=True):
        assert_bitwise(a, b)
    assert all(bool(r.mask.all()) for r in recs)


def test_ttt3r_memix_with_k_equal_S_equals_ttt3r(tiny_linear, views):
    _, ref, rec_ref = run(tiny_linear, views, "ttt3r")
    pol = memix.load_policy("ttt3r_memix").override({"selector.params.k": S})
    _, states, _ = run(tiny_linear, views, pol)
    for a, b in zip(states[1:], ref[1:], strict=True):  # from frame 1 on (and frame 0 too)
        assert_bitwise(a, b)
    # the TTT3R gate is soft after frame 0: the equivalence is not a trivial all-ones gate
    assert any(float(r.gate.min()) < 0.99 for r in rec_ref[1:])


@pytest.mark.parametrize("first_frame", ["masked", "full"])
def test_k_zero_freezes_the_state(tiny_linear, views, first_frame):
    pol = memix.load_policy("cut3r_memix").override(
        {"selector.params.k": 0, "first_frame": first_frame}
    )
    _, states, _ = run(tiny_linear, views, pol)
    start = 0 if first_frame == "masked" else 1  # 'full' writes frame 0 completely
    for t in range(start + 1, len(states)):
        assert_bitwise(states[t], states[t - 1])


def test_unselected_tokens_keep_previous_bits(tiny_linear, views):
    pol = memix.load_policy("cut3r_memix").override({"selector.params.k": 13})
    _, states, recs = run(tiny_linear, views, pol)
    for t, rec in enumerate(recs):
        keep = ~rec.mask[0]
        assert int(rec.mask[0].sum()) == 13
        assert_bitwise(states[t + 1][0, keep], states[t][0, keep])
        assert not torch.equal(states[t + 1][0, ~keep], states[t][0, ~keep])


def test_gates_never_change_the_current_frame(tiny_linear, views, baseline):
    outs, _, _ = run(tiny_linear, views[:1], "ttt3r_memix")
    for k in baseline[0][0]:
        assert_bitwise(outs[0][k], baseline[0][0][k])


def test_attention_captured_only_when_needed(tiny_linear, views):
    L = tiny_linear.config.dec_depth
    _, _, recs = run(tiny_linear, views[:3], "cut3r_memix")
    assert all(r.attention_calls == 0 for r in recs)
    _, _, recs = run(tiny_linear, views[:3], "ttt3r")
    assert all(r.attention_calls == L for r in recs)
    H, d = tiny_linear.config.state_dec_num_heads, 96 // 6
    n_keys = 1 + 12  # pose key + 3x4 patches of a 48x64 image
    assert recs[1].attention_shapes[0] == ((1, H, S, d), (1, H, n_keys, d))


def test_ttt3r_gate_matches_explicit_logits(tiny_linear, views):
    """β = σ(mean over layers, heads, keys of the state cross-attention logits)."""
    logits = []

    def grab(i, q, k, scale):
        logits.append((q @ k.transpose(-1, -2) * scale).mean(dim=(1, 3)))

    from memix.patching import capture_sdpa

    cap = capture_sdpa([b.cross_attn for b in tiny_linear.dec_blocks_state], grab)
    try:
        _, _, recs = run(tiny_linear, views[:2], "ttt3r")
    finally:
        cap.remove()
    L = tiny_linear.config.dec_depth
    beta = torch.sigmoid(torch.stack(logits[L : 2 * L]).mean(0))
    torch.testing.assert_close(recs[1].gate, beta, rtol=1e-5, atol=1e-6)


def test_per_layer_writer_blends_inside_every_layer(tiny_linear, views, baseline):
    L = tiny_linear.config.dec_depth
    pol = memix.load_policy("ttt3r_memix_per_layer").override({"selector.params.k": 20})
    outs, _, recs = run(tiny_linear, views[:3], pol)
    assert all(r.layer_calls == L for r in recs)
    # per-layer write-back changes the current frame's outputs (after frame 0's full rule)
    assert not torch.equal(outs[1]["pts3d_in_self_view"], baseline[0][1]["pts3d_in_self_view"])
    pol_all = memix.load_policy("ttt3r_memix_per_layer").override(
        {"selector.params.k": S, "gate.name": "none"}
    )
    _, states, _ = run(tiny_linear, views[:3], pol_all)
    for a, b in zip(states, baseline[1][:4], strict=True):
        assert_bitwise(a, b)


def test_every_preset_runs_and_detach_restores_the_model(tiny_linear, views, baseline):
    for name in list_presets():
        _, states, recs = run(tiny_linear, views[:3], name)
        assert len(recs) == 3, name
        assert all(torch.isfinite(s).all() for s in states), name
    _, states, _ = run(tiny_linear, views, None)  # after all the attach/detach cycles
    for a, b in zip(states, baseline[1], strict=True):
        assert_bitwise(a, b)
    assert "_recurrent_rollout" not in tiny_linear.__dict__
    assert "_init_state" not in tiny_linear.__dict__
    blk = tiny_linear.dec_blocks_state[0]
    assert not blk._forward_hooks and not blk.cross_attn._forward_pre_hooks


def test_first_frame_after_reset(tiny_linear):
    views = make_views(4, reset={1: True})
    _, _, recs = run(tiny_linear, views, "ttt3r")
    assert [r.first_frame for r in recs] == [True, False, True, False]
    _, _, recs = run(tiny_linear, views, "ttt3r", adapter=Cut3rAdapter(reset_starts_stream=False))
    assert [r.first_frame for r in recs] == [True, False, False, False]


def test_dpt_backbone_runs_the_memix_presets(tiny_dpt):
    views = make_views(3, seed=3)
    _, base_states, _ = run(tiny_dpt, views)
    pol = memix.load_policy("cut3r_memix").override({"selector.params.k": S})
    _, states, _ = run(tiny_dpt, views, pol)
    for a, b in zip(states, base_states, strict=True):
        assert_bitwise(a, b)
    _, states, recs = run(tiny_dpt, views, "ttt3r_memix")
    assert int(recs[0].mask.sum()) == round(S * 708 / 768)
